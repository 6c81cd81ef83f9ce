"""Gymnasium environments over an ECMSim server: ``ECMSim-v0`` (one env) and a ``VectorEnv`` whose
batch is one server group (the server batches; no Python subprocesses).

Observations are a Dict: ``rgb`` uint8 ``(H, W, 3)`` and, unless depth is off, ``depth`` ``(H, W, 1)``
(0 = no point) in the encoding the ``depth`` argument names (:data:`DEPTH_MODES`): float32 mm (the
default), uint16 in units of ``depth_scale_mm`` (1/64 mm, as the server sends it), or uint8 scaled
over ``0..depth_max_mm`` (an image to Stable-Baselines3's CNNs). Arrays are read-only views of the
received reply (uint8 depth excepted), or of the vector env's observation arena, where they stay
valid until the step after next; copy to modify or to keep.
Actions are ``Box(-1, 1, (6,))``: camera translation and rotation in the current camera frame,
scaled to 1.5 mm and 3° (PROTOCOL.md §3.1).

With ``observation="state"`` the envs observe no images: the Dict holds ``state``, float32 ``(6,)``,
the motion from the camera to the goal (mm, rad; PROTOCOL.md §3.7). The episodes are those of an
image env of the same size and seed. A sanity mode for learning algorithms, which no image result
may mix with.
"""

from __future__ import annotations

import logging
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .client import RESET_INFO_KEYS, Client, Group, StepResult

_INFO_KEYS = (
    "success",
    "position_error_mm",
    "rotation_error_deg",
    "steps",
    "clipped",
    "out_of_scene",
    "scene",
    "pose",
    "reset",
)


# Upper bound of the float32 depth Box: scenes' far planes are far below it (generated ones: 250 mm),
# and it is the largest depth uint16 transport can carry.
DEPTH_MAX_MM = 1024.0

#: The ``depth`` encodings of the envs: what each observation holds and what the server is asked for.
#: uint16 is the server's own encoding (no conversion, half float32's bytes); uint8 is made from it.
DEPTH_MODES = {"float32": "float32", "uint16": "uint16", "uint8": "uint16", "none": "none"}

#: The default ``depth_max_mm`` of uint8 depth: just beyond the generated scenes' far plane (250 mm).
DEPTH_UINT8_MAX_MM = 256.0

#: Seconds a pooled env waits for a server that went away, as ``illc train --grace`` does.
POOL_GRACE_S = 120.0


class DepthCodec:
    """One depth encoding (:data:`DEPTH_MODES`): its space and the conversion from the reply's.

    Args:
        depth: ``"float32"`` (mm), ``"uint16"`` (units of the group's ``depth_scale_mm``), ``"uint8"``
            (``round(mm * 255 / max_mm)``, 255 from ``max_mm`` on; 0 stays "no point") or ``"none"``;
            True and False mean ``"float32"`` and ``"none"``.
        max_mm: The depth that uint8 shows as 255.
    """

    def __init__(self, depth: bool | str = True, max_mm: float = DEPTH_UINT8_MAX_MM):
        mode = ("float32" if depth else "none") if isinstance(depth, bool) else depth
        if mode not in DEPTH_MODES:
            raise ValueError(f"depth {depth!r}: one of {', '.join(DEPTH_MODES)} (or True/False)")
        if not max_mm > 0:
            raise ValueError(f"depth_max_mm {max_mm!r}: must be > 0")
        self.mode, self.max_mm = mode, float(max_mm)
        #: What ``create`` asks the server for.
        self.request = DEPTH_MODES[mode]
        self._lut: np.ndarray | None = None

    @property
    def on(self) -> bool:
        """Whether observations have depth."""
        return self.mode != "none"

    def box(self, height: int, width: int) -> spaces.Box:
        """The single-env depth space, ``(H, W, 1)``."""
        shape = (height, width, 1)
        if self.mode == "uint16":
            return spaces.Box(0, np.iinfo(np.uint16).max, shape, np.uint16)
        if self.mode == "uint8":
            return spaces.Box(0, 255, shape, np.uint8)
        return spaces.Box(0.0, DEPTH_MAX_MM, shape, np.float32)

    def convert(self, depth: np.ndarray | None, scale_mm: float) -> np.ndarray | None:
        """The reply's depth ``[..., H, W]`` as this encoding's ``[..., H, W, 1]`` (a view unless uint8)."""
        if depth is None:
            return None
        if self.mode == "uint8":
            if self._lut is None:
                # One table lookup per pixel: every uint16 value's uint8, clipped, 0 kept as "no point".
                mm = np.arange(1 << 16, dtype=np.float64) * scale_mm
                self._lut = np.minimum(np.rint(mm * (255.0 / self.max_mm)), 255).astype(np.uint8)
            depth = self._lut[depth]
        elif self.mode == "float32" and depth.dtype == np.uint16:
            depth = depth.astype(np.float32) * np.float32(scale_mm)
        return depth[..., None]


#: What an env can observe: images (the default) or the state of PROTOCOL.md §3.7.
OBSERVATIONS = ("images", "state")

#: A state env's observation: the motion to the goal, translation (mm) and Euler angles (rad).
STATE_SPACE = spaces.Box(-np.inf, np.inf, (6,), np.float32)


def _check_observation(observation: str, depth: bool | str, render_mode: str | None) -> None:
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation must be one of {OBSERVATIONS}, not {observation!r}")
    if observation == "state":
        if depth not in (True, False, "none"):
            raise ValueError(f"depth={depth!r}: a state env observes no images; leave depth out")
        if render_mode is not None:
            raise ValueError("a state env has no images to render: render_mode must be None")


def observation_space(
    width: int, height: int, depth: bool | str | DepthCodec, observation: str = "images"
) -> spaces.Dict:
    """The single-env observation space (``depth``: a :class:`DepthCodec` or its ``depth`` argument)."""
    if observation == "state":
        return spaces.Dict({"state": STATE_SPACE})
    codec = depth if isinstance(depth, DepthCodec) else DepthCodec(depth)
    parts: dict[str, spaces.Space] = {"rgb": spaces.Box(0, 255, (height, width, 3), np.uint8)}
    if codec.on:
        parts["depth"] = codec.box(height, width)
    return spaces.Dict(parts)


_AUTORESET = {
    AutoresetMode.NEXT_STEP: "next_step",
    AutoresetMode.SAME_STEP: "same_step",
    AutoresetMode.DISABLED: "disabled",
}

ACTION_SPACE = spaces.Box(-1.0, 1.0, (6,), np.float32)


def _obs(r: StepResult, group: Group, codec: DepthCodec) -> dict[str, np.ndarray]:
    if r.state is not None:
        return {"state": r.state}
    out = {"rgb": r.rgb}
    depth = codec.convert(r.depth, group.depth_scale_mm)
    if depth is not None:
        out["depth"] = depth
    return out


def _create(client: Client, num_envs: int, split, scenes, width, height, codec: DepthCodec, max_steps, autoreset,
            seed: int = 0, observation: str = "images", arena: bool = False) -> Group:  # fmt: skip
    """The group behind an env: named scenes, else a split; depth as ``codec`` asks the server;
    frames through an observation arena when ``arena`` and the server can reach it."""
    state = observation == "state"
    return client.create_group(
        num_envs, arena=arena and not state, split=None if scenes else split, scenes=list(scenes) if scenes else None,
        width=width,
        height=height, depth="none" if state else codec.request, max_steps=max_steps, seed=seed,
        autoreset=autoreset, observation="state" if state else None,
    )  # fmt: skip


def _connect(client: Client | None, endpoint: str | None, config_file: str | None) -> tuple[Client, bool]:
    if client is not None:
        return client, False
    return Client(endpoint, config_file=config_file), True


class ECMSimEnv(gym.Env):
    """One laparoscope env (a server group of one, autoreset off).

    Args:
        endpoint: Server endpoint (default ``$ECMSIM_ENDPOINT`` or ``tcp/127.0.0.1:7447``).
        split: Scene split to draw episodes from (``train``/``test``/``all``), unless ``scenes``.
        scenes: Scene names.
        width: Image width.
        height: Image height.
        depth: Depth encoding, one of :data:`DEPTH_MODES`: ``"float32"`` mm (or True), ``"uint16"``
            (1/64 mm units, the server's), ``"uint8"`` (scaled over ``0..depth_max_mm``: an image
            to Stable-Baselines3) or ``"none"`` (or False).
        max_steps: Steps before truncation (server default 16).
        render_mode: ``"rgb_array"`` or None.
        client: An existing :class:`Client` to share (else one is opened and owned).
        config_file: Zenoh JSON5 config for an owned client.
        depth_max_mm: With ``depth="uint8"``: the depth shown as 255 (farther points too).
        observation: ``"images"`` or ``"state"`` (the goal relative to the camera, no images).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        endpoint: str | None = None,
        split: str | None = "train",
        scenes: list[str] | None = None,
        width: int = 160,
        height: int = 128,
        depth: bool | str = True,
        max_steps: int | None = None,
        render_mode: str | None = None,
        client: Client | None = None,
        config_file: str | None = None,
        depth_max_mm: float = DEPTH_UINT8_MAX_MM,
        observation: str = "images",
    ):
        _check_observation(observation, depth, render_mode)
        self._depth = DepthCodec(depth, depth_max_mm)
        self.client, self._owns_client = _connect(client, endpoint, config_file)
        self.group = _create(
            self.client, 1, split, scenes, width, height, self._depth, max_steps, "disabled", 0, observation
        )
        self.observation_space = observation_space(width, height, self._depth, observation)
        self.action_space = ACTION_SPACE
        self.render_mode = render_mode
        self._last: StepResult | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Starts an episode; ``seed`` reseeds the episode stream, ``options={"scene": name}`` picks the scene."""
        super().reset(seed=seed)
        scene = (options or {}).get("scene")
        r = self.group.reset(seed=seed, scenes=[scene] if scene else None)
        self._last = r
        return self._single_obs(r), self._single_info(r)

    def step(self, action):
        """One camera motion."""
        a = np.asarray(action, dtype=np.float32).reshape(1, 6)
        r = self.group.step(a)
        self._last = r
        return (
            self._single_obs(r),
            float(r.reward[0]),
            bool(r.terminated[0]),
            bool(r.truncated[0]),
            self._single_info(r),
        )

    def expert_action(self) -> np.ndarray:
        """The expert policy's action from the current pose."""
        return self.group.expert()[0]

    def render(self):
        """The current RGB frame (``rgb_array``)."""
        if self._last is None or self._last.rgb is None:
            return None
        return np.array(self._last.rgb[0])

    def close(self):
        """Closes the group (and the client if this env opened it)."""
        self.group.close()
        if self._owns_client:
            self.client.close()

    def _single_obs(self, r: StepResult) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in _obs(r, self.group, self._depth).items()}

    def _single_info(self, r: StepResult) -> dict[str, Any]:
        info = {k: r.info[k][0] for k in _INFO_KEYS}
        info["scene_name"] = self.group.scenes[int(info["scene"])]
        return info


class ECMSimVectorEnv(VectorEnv):
    """N envs in one server group, stepped in one batched call.

    Autoreset is gymnasium's ``NEXT_STEP`` (the default) or ``SAME_STEP``/``DISABLED``, declared in
    ``metadata["autoreset_mode"]`` and implemented by the server with the same semantics. In
    ``SAME_STEP`` the ended envs' last observations are in ``info["final_obs"]`` (with
    ``info["_final_obs"]`` as mask) and their infos in ``info["final_info"]``; ``info`` itself
    describes the new episodes' first state, as the observation beside it does.

    Args:
        num_envs: N.
        endpoint: Server endpoint.
        split: Scene split (unless ``scenes``).
        scenes: Scene names.
        width: Image width.
        height: Image height.
        depth: Depth encoding (:data:`DEPTH_MODES`), as :class:`ECMSimEnv`'s.
        max_steps: Steps before truncation.
        autoreset_mode: A :class:`gymnasium.vector.AutoresetMode`.
        seed: Group seed used until ``reset(seed=...)``.
        client: An existing :class:`Client` to share.
        config_file: Zenoh JSON5 config for an owned client.
        render_mode: ``"rgb_array"`` or None.
        pool: Spread the envs over every live server behind ``endpoint`` (a router) that hosts
            ``split`` (:class:`~ecmsim_agents.pool.GroupPool`): the same seed gives the same
            episodes as one server would.
        grace_s: With ``pool``: seconds a lost server's envs wait for a live server to take them
            (a restart, a router restart) before :class:`~ecmsim_agents.client.NoServerError`;
            the default is ``illc train --grace``'s. The wait is logged as a warning.
        depth_max_mm: With ``depth="uint8"``: the depth shown as 255.
        observation: ``"images"`` or ``"state"`` (one server's group; not with ``pool``).
        arena: Frames through an observation arena (PROTOCOL.md §3.8) when the server is on this
            host: no copy of them anywhere on the client's side. The observation arrays are then
            views of it, valid until the step after next (copy to keep them longer); elsewhere,
            and with ``pool``, they come in replies as without.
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
        autoreset_mode: AutoresetMode = AutoresetMode.NEXT_STEP,
        seed: int = 0,
        client: Client | None = None,
        config_file: str | None = None,
        render_mode: str | None = None,
        pool: bool = False,
        grace_s: float = POOL_GRACE_S,
        depth_max_mm: float = DEPTH_UINT8_MAX_MM,
        observation: str = "images",
        arena: bool = True,
    ):
        mode = AutoresetMode(autoreset_mode)
        _check_observation(observation, depth, render_mode)
        self._depth = DepthCodec(depth, depth_max_mm)
        if pool and observation == "state":
            raise ValueError("a pool spreads image groups; a state env is one server's group (pool=False)")
        if pool:
            if scenes or client:
                raise ValueError("a pool draws from a split over its own sessions: no scenes, no client")
            from .pool import GroupPool

            self.client, self._owns_client = None, False
            self.group = GroupPool(
                endpoint, num_envs, split or "train", config_file, width=width, height=height,
                depth=self._depth.request, max_steps=max_steps, seed=seed, autoreset=_AUTORESET[mode],
                grace=grace_s, log=logging.getLogger(__name__).warning,
            )  # fmt: skip
        else:
            self.client, self._owns_client = _connect(client, endpoint, config_file)
            self.group = _create(
                self.client, num_envs, split, scenes, width, height, self._depth, max_steps, _AUTORESET[mode], seed,
                observation, arena,
            )  # fmt: skip
        self.num_envs = num_envs
        self.metadata = {"autoreset_mode": mode, "render_modes": ["rgb_array"]}
        self.render_mode = render_mode
        self.single_observation_space = observation_space(width, height, self._depth, observation)
        self.single_action_space = ACTION_SPACE
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._last: StepResult | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Resets all envs, or those of ``options["reset_mask"]``; ``options["scenes"]`` names one
        scene per reset env."""
        if seed is not None and not isinstance(seed, int):
            seed = int(np.asarray(seed).reshape(-1)[0])
        super().reset(seed=seed)
        options = options or {}
        r = self.group.reset(mask=options.get("reset_mask"), seed=seed, scenes=options.get("scenes"))
        self._last = r
        return _obs(r, self.group, self._depth), self._infos(r)

    def step(self, actions):
        """Steps all envs with ``actions`` of shape ``(N, 6)``."""
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions) -> None:
        """Sends the step and returns at once (as gymnasium's ``AsyncVectorEnv``): the server
        renders while the caller works, on another env's observations, say."""
        self.group.step_async(np.asarray(actions, dtype=np.float32).reshape(self.num_envs, 6))

    def step_wait(self):
        """The result of :meth:`step_async`'s step, as :meth:`step` returns it."""
        r = self.group.step_wait()
        self._last = r
        infos = self._infos(r)
        if r.final_envs is not None and len(r.final_envs):
            mask = np.zeros(self.num_envs, bool)
            mask[r.final_envs] = True
            final_obs = np.empty(self.num_envs, dtype=object)
            final_depth = self._depth.convert(r.final_depth, self.group.depth_scale_mm)
            for k, e in enumerate(r.final_envs):
                if r.final_state is not None:
                    final_obs[e] = {"state": r.final_state[k]}
                    continue
                o = {"rgb": r.final_rgb[k]}
                if final_depth is not None:
                    o["depth"] = final_depth[k]
                final_obs[e] = o
            infos["final_obs"], infos["_final_obs"] = final_obs, mask
            infos["final_info"], infos["_final_info"] = {k: r.info[k] for k in _INFO_KEYS}, mask
            if r.reset_info is not None:
                # As gymnasium's SAME_STEP: the info beside an observation describes it, the new
                # episode's first state (reset_info); the ended step's is in final_info.
                for k in RESET_INFO_KEYS:
                    infos[k] = np.array(infos[k])
                    infos[k][r.final_envs] = r.reset_info[k]
                for k, start in (("steps", 0), ("clipped", False), ("out_of_scene", 0)):
                    infos[k] = np.array(infos[k])
                    infos[k][r.final_envs] = start
        return _obs(r, self.group, self._depth), r.reward, r.terminated, r.truncated, infos

    def expert_actions(self) -> np.ndarray:
        """The expert policy's actions for every env (``(N, 6)``)."""
        return self.group.expert()

    def render(self):
        """The RGB frames of all envs (``(N, H, W, 3)``)."""
        return None if self._last is None or self._last.rgb is None else np.array(self._last.rgb)

    def close_extras(self, **kwargs):
        """Closes the group (and the client if this env opened it)."""
        self.group.close()
        if self._owns_client:
            self.client.close()

    def _infos(self, r: StepResult) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        valid = np.ones(self.num_envs, bool)
        for k in _INFO_KEYS:
            out[k], out["_" + k] = r.info[k], valid
        # A pool: the envs whose episode ended with their server, or because they moved to another.
        for k in ("server_lost", "moved"):
            if k in r.info:
                out[k], out["_" + k] = r.info[k], valid
        return out


def register_envs() -> None:
    """Registers ``ECMSim-v0`` (single) and ``ECMSim-vector-v0`` with gymnasium."""
    if "ECMSim-v0" not in gym.registry:
        gym.register(
            id="ECMSim-v0",
            entry_point="ecmsim_agents.gym_env:ECMSimEnv",
            vector_entry_point="ecmsim_agents.gym_env:ECMSimVectorEnv",
            disable_env_checker=True,
        )
