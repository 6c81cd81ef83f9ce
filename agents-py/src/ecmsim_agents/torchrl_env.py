"""A batched TorchRL environment over one ECMSim server group.

Batch size ``[N]``. Observations: ``rgb`` uint8 ``[N, H, W, 3]``, ``depth`` float32 mm
``[N, H, W, 1]`` (unless off), plus per-env facts ``success``, ``position_error_mm``,
``rotation_error_deg`` (``[N, 1]``) and ``episode_steps`` (int64 ``[N, 1]``). Action: float32
``[N, 6]`` in [-1, 1]. The server's autoreset is disabled: TorchRL resets finished envs itself
through ``"_reset"`` (partial resets), which become one masked ``reset`` call.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .client import Client, StepResult
from .gym_env import DEPTH_MAX_MM


class ECMSimTorchEnv(EnvBase):
    """N envs of one server group as a TorchRL ``EnvBase``.

    Args:
        num_envs: N.
        endpoint: Server endpoint.
        split: Scene split (unless ``scenes``).
        scenes: Scene names.
        width: Image width.
        height: Image height.
        depth: Include depth.
        max_steps: Steps before truncation.
        seed: Group seed (``set_seed`` overrides it at the next reset).
        client: An existing :class:`Client` to share.
        config_file: Zenoh JSON5 config for an owned client.
        device: Torch device of the tensors.
        group: An existing group to step instead of creating one, such as a
            :class:`~ecmsim_agents.pool.GroupPool` over several servers; it must have
            ``num_envs`` envs with autoreset ``disabled``, and the env closes it.
    """

    def __init__(
        self,
        num_envs: int,
        endpoint: str | None = None,
        split: str | None = "train",
        scenes: list[str] | None = None,
        width: int = 160,
        height: int = 128,
        depth: bool = True,
        max_steps: int | None = None,
        seed: int = 0,
        client: Client | None = None,
        config_file: str | None = None,
        device: str | torch.device = "cpu",
        group=None,
    ):
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        if group is not None:
            if group.num_envs != num_envs or group.autoreset != "disabled":
                raise ValueError("the group must have num_envs envs with autoreset 'disabled'")
            self._owns_client, self.client, self.group = False, None, group
        else:
            self._owns_client = client is None
            self.client = client if client is not None else Client(endpoint, config_file=config_file)
            self.group = self.client.env_group(
                num_envs, split, scenes, width, height, depth, max_steps, "disabled", seed
            )
        self._depth = depth
        self._pending_seed: int | None = None
        n = (num_envs,)
        obs = {
            "rgb": Bounded(0, 255, shape=n + (height, width, 3), dtype=torch.uint8, device=device),
            "success": Categorical(2, shape=n + (1,), dtype=torch.bool, device=device),
            "position_error_mm": Unbounded(shape=n + (1,), dtype=torch.float32, device=device),
            "rotation_error_deg": Unbounded(shape=n + (1,), dtype=torch.float32, device=device),
            "episode_steps": Unbounded(shape=n + (1,), dtype=torch.int64, device=device),
        }
        if depth:
            obs["depth"] = Bounded(0.0, DEPTH_MAX_MM, shape=n + (height, width, 1), dtype=torch.float32, device=device)
        self.observation_spec = Composite(obs, shape=n, device=device)
        self.action_spec = Bounded(-1.0, 1.0, shape=n + (6,), dtype=torch.float32, device=device)
        self.reward_spec = Unbounded(shape=n + (1,), dtype=torch.float32, device=device)
        flag = Categorical(2, shape=n + (1,), dtype=torch.bool, device=device)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=n, device=device)

    def _tensors(self, r: StepResult, done: bool) -> dict[str, torch.Tensor]:
        dev = self.device

        def col(a: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
            return torch.as_tensor(np.array(a), device=dev).to(dtype).reshape(-1, 1)

        out = {
            "rgb": torch.as_tensor(np.array(r.rgb), device=dev),
            "success": col(r.info["success"], torch.bool),
            "position_error_mm": col(r.info["position_error_mm"], torch.float32),
            "rotation_error_deg": col(r.info["rotation_error_deg"], torch.float32),
            "episode_steps": col(r.info["steps"], torch.int64),
        }
        if self._depth:
            out["depth"] = torch.as_tensor(np.array(r.depth), device=dev).unsqueeze(-1)
        if done:
            term = col(r.terminated, torch.bool)
            trunc = col(r.truncated, torch.bool)
        else:
            term = torch.zeros(self.batch_size + (1,), dtype=torch.bool, device=dev)
            trunc = term.clone()
        out.update(terminated=term, truncated=trunc, done=term | trunc)
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1).cpu().numpy()
        seed, self._pending_seed = self._pending_seed, None
        r = self.group.reset(mask=mask, seed=seed)
        return TensorDict(self._tensors(r, done=False), batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").detach().to("cpu", torch.float32).numpy()
        r = self.group.step(actions)
        out = self._tensors(r, done=True)
        out["reward"] = torch.as_tensor(np.array(r.reward), device=self.device).reshape(-1, 1)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        self._pending_seed = None if seed is None else int(seed)

    def expert_actions(self) -> torch.Tensor:
        """The expert policy's actions for the current poses (``[N, 6]``)."""
        return torch.as_tensor(np.array(self.group.expert()), device=self.device)

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Closes the group (and the client if this env opened it)."""
        if not self.group.closed:
            self.group.close()
            if self._owns_client:
                self.client.close()
        super().close(raise_if_closed=False)
