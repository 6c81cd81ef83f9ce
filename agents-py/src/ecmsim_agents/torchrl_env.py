"""A batched TorchRL environment over one ECMSim server group.

Batch size ``[N]``. Observations: ``rgb`` uint8 ``[N, H, W, 3]``, ``depth`` ``[N, H, W, 1]`` in the
encoding ``depth`` names (float32 mm by default; :data:`~ecmsim_agents.gym_env.DEPTH_MODES`), plus
per-env facts ``success``, ``position_error_mm``, ``rotation_error_deg`` (``[N, 1]``) and
``episode_steps`` (int64 ``[N, 1]``). Action: float32 ``[N, 6]`` in [-1, 1].

Finished envs restart without a second round trip: the group autoresets in the same step
(PROTOCOL.md §3.3, ``same_step``), so a step's reply holds the ended envs' last frames
(``final_obs``, which become the step's ``next`` observation) and the first state of their new
episodes (their frames in ``obs``, their facts in ``reset_info``), which :meth:`maybe_reset`, the
partial reset of TorchRL's collectors and ``step_and_maybe_reset``, hands over with no server
call and no masked merge. A group given with autoreset ``disabled`` (a pool of servers that
predates it, say) is reset as TorchRL does it otherwise: one masked ``reset`` call.

With ``observation="state"`` there are no ``rgb`` and ``depth``: ``state`` float32 ``[N, 6]`` is the
motion from each camera to its goal (mm, rad; PROTOCOL.md §3.7).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .client import Client, ECMSimError, StepResult
from .gym_env import DEPTH_UINT8_MAX_MM, DepthCodec, _check_observation, _create

# torch's uint16 has no comparisons (which specs need): uint16 depth arrives as int32, the same units.
_TORCH_DTYPES = {"float32": torch.float32, "uint16": torch.int32, "uint8": torch.uint8}


class ECMSimTorchEnv(EnvBase):
    """N envs of one server group as a TorchRL ``EnvBase``.

    Args:
        num_envs: N.
        endpoint: Server endpoint.
        split: Scene split (unless ``scenes``).
        scenes: Scene names.
        width: Image width.
        height: Image height.
        depth: Depth encoding: ``"float32"`` mm (or True), ``"uint16"`` (1/64 mm units, the
            server's, as int32 tensors), ``"uint8"`` (scaled over ``0..depth_max_mm``) or ``"none"``
            (or False).
        max_steps: Steps before truncation.
        seed: Group seed (``set_seed`` overrides it at the next reset).
        client: An existing :class:`Client` to share.
        config_file: Zenoh JSON5 config for an owned client.
        device: Torch device of the tensors.
        group: An existing group to step instead of creating one, such as a
            :class:`~ecmsim_agents.pool.GroupPool` over several servers; it must have
            ``num_envs`` envs with autoreset ``same_step`` (or ``disabled``: partial resets are
            then masked ``reset`` calls) and depth as ``depth`` asks the server
            (``DepthCodec(depth).request``), and the env closes it.
        depth_max_mm: With ``depth="uint8"``: the depth shown as 255.
        observation: ``"images"`` or ``"state"`` (no images: the goal relative to the camera).
        arena: Frames through an observation arena (PROTOCOL.md §3.8) when the server is on this
            host: one copy of them (into the env's tensors) instead of two.
    """

    def __init__(
        self,
        num_envs: int,
        endpoint: str | None = None,
        split: str | None = "train",
        scenes: list[str] | None = None,
        width: int = 160,
        height: int = 128,
        depth: bool | str = True,
        max_steps: int | None = None,
        seed: int = 0,
        client: Client | None = None,
        config_file: str | None = None,
        device: str | torch.device = "cpu",
        group=None,
        depth_max_mm: float = DEPTH_UINT8_MAX_MM,
        observation: str = "images",
        arena: bool = True,
    ):
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        _check_observation(observation, depth, None)
        self._state = observation == "state"
        self._depth = DepthCodec(False if self._state else depth, depth_max_mm)
        if group is not None:
            if group.num_envs != num_envs or group.autoreset not in ("same_step", "disabled"):
                raise ValueError("the group must have num_envs envs with autoreset 'same_step' or 'disabled'")
            if getattr(group, "observation", "images") != observation:
                raise ValueError(f"observation {observation!r} needs a group that observes {observation!r}")
            if group.depth != self._depth.request:
                raise ValueError(f"depth {self._depth.mode!r} needs a group with depth {self._depth.request!r}")
            self._owns_client, self.client, self.group = False, None, group
        else:
            self._owns_client = client is None
            self.client = client if client is not None else Client(endpoint, config_file=config_file)
            self.group = _create(
                self.client, num_envs, split, scenes, width, height, self._depth, max_steps, "same_step", seed,
                observation, arena,
            )  # fmt: skip
        self._same_step = self.group.autoreset == "same_step"
        # After a same-step reply: the new episodes' first state, and which envs ended.
        self._started: tuple[TensorDict, np.ndarray] | None = None
        self._pending_seed: int | None = None
        n = (num_envs,)
        if self._state:
            seen = {"state": Unbounded(shape=n + (6,), dtype=torch.float32, device=device)}
        else:
            seen = {"rgb": Bounded(0, 255, shape=n + (height, width, 3), dtype=torch.uint8, device=device)}
        obs = {
            **seen,
            "success": Categorical(2, shape=n + (1,), dtype=torch.bool, device=device),
            "position_error_mm": Unbounded(shape=n + (1,), dtype=torch.float32, device=device),
            "rotation_error_deg": Unbounded(shape=n + (1,), dtype=torch.float32, device=device),
            "episode_steps": Unbounded(shape=n + (1,), dtype=torch.int64, device=device),
        }
        if self._depth.on:
            box = self._depth.box(height, width)
            obs["depth"] = Bounded(box.low.flat[0].item(), box.high.flat[0].item(), shape=n + box.shape,
                                   dtype=_TORCH_DTYPES[self._depth.mode], device=device)  # fmt: skip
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
            **self._frames(r.state, r.rgb, r.depth),
            "success": col(r.info["success"], torch.bool),
            "position_error_mm": col(r.info["position_error_mm"], torch.float32),
            "rotation_error_deg": col(r.info["rotation_error_deg"], torch.float32),
            "episode_steps": col(r.info["steps"], torch.int64),
        }
        if done:
            term = col(r.terminated, torch.bool)
            trunc = col(r.truncated, torch.bool)
        else:
            term = torch.zeros(self.batch_size + (1,), dtype=torch.bool, device=dev)
            trunc = term.clone()
        out.update(terminated=term, truncated=trunc, done=term | trunc)
        return out

    def _frames(self, state, rgb, depth) -> dict[str, torch.Tensor]:
        """The observation entries of a reply's arrays (all envs', or same-step's final ones)."""
        dev = self.device
        # The reply's own arrays are read-only views: torch gets a copy (uint8's is one already).
        if self._state:
            return {"state": torch.as_tensor(np.array(state), device=dev)}
        out = {"rgb": torch.as_tensor(np.array(rgb), device=dev)}
        if self._depth.on:
            d = self._depth.convert(depth, self.group.depth_scale_mm)
            d = d.astype(np.int32) if d.dtype == np.uint16 else d if d.flags.writeable else np.array(d)
            out["depth"] = torch.as_tensor(d, device=dev)
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(-1).cpu().numpy()
        started, self._started = self._started, None
        if started is not None and mask is not None and self._pending_seed is None:
            # The server restarted these envs in the step that ended them: nothing to ask it.
            first, ended = started
            if np.array_equal(mask, ended):
                return first
        seed, self._pending_seed = self._pending_seed, None
        r = self.group.reset(mask=mask, seed=seed)
        return TensorDict(self._tensors(r, done=False), batch_size=self.batch_size, device=self.device)

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """TorchRL's partial reset after a step (``step_and_maybe_reset``, collectors). With
        same-step autoreset the envs that ended were restarted by that step: their new
        episodes' frames and facts replace the entries, with no server call and no masked merge
        (the step's own ``next`` entries, the ended episodes' last state, are left as they are)."""
        if not self._same_step:
            return super().maybe_reset(tensordict)
        started, self._started = self._started, None
        if started is None:
            return tensordict
        out = tensordict.copy()
        out.update(started[0])
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").detach().to("cpu", torch.float32).numpy()
        self._started = None
        r = self.group.step(actions)
        out = self._tensors(r, done=True)
        out["reward"] = torch.as_tensor(np.array(r.reward), device=self.device).reshape(-1, 1)
        if self._same_step and r.final_envs is not None and len(r.final_envs):
            self._started = self._restarted(r, out)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _restarted(self, r: StepResult, out: dict[str, torch.Tensor]) -> tuple[TensorDict, np.ndarray]:
        """Same-step autoreset: the state every env starts its next step from and which envs
        ended (a bool mask), with ``out`` made the step's own result, in which the ended envs
        show their last frames (``final_obs``; their facts are the ending step's already)."""
        dev = self.device
        starts = r.reset_info
        if starts is None:
            raise ECMSimError(
                "a same-step reply without reset_info (the new episodes' first state): the server predates it; "
                "update it, or give the env a group with autoreset 'disabled'"
            )
        ended = torch.as_tensor(np.asarray(r.final_envs, np.int64), device=dev)
        started: dict[str, torch.Tensor] = {}
        for key, last in self._frames(r.final_state, r.final_rgb, r.final_depth).items():
            started[key] = out[key]  # the reply's frames: the new episodes' first ones
            out[key] = out[key].clone()
            out[key][ended] = last
        facts = {"success": torch.bool, "position_error_mm": torch.float32, "rotation_error_deg": torch.float32}
        for key, dtype in facts.items():
            started[key] = out[key].clone()
            started[key][ended] = torch.as_tensor(np.array(starts[key]), device=dev).to(dtype).reshape(-1, 1)
        started["episode_steps"] = out["episode_steps"].clone()
        started["episode_steps"][ended] = 0
        not_done = torch.zeros_like(out["done"])
        started.update(done=not_done, terminated=not_done.clone(), truncated=not_done.clone())
        mask = np.zeros(self.batch_size[0], bool)
        mask[np.asarray(r.final_envs, np.int64)] = True
        return TensorDict(started, batch_size=self.batch_size, device=dev), mask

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
