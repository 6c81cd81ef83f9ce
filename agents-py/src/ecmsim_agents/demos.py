"""Demonstrations as a torch ``Dataset`` and as a TorchRL replay buffer.

Two sources, one layout: the folders ``ecmsim demos`` writes (docs/demos.md: safetensors shards,
states stored once, transitions by index) and the server's ``demos`` method (paged over the
protocol). Each item is a transition: ``rgb`` uint8 ``[H, W, 3]``, ``depth`` float32 mm ``[H, W, 1]``,
``next_rgb``, ``next_depth``, ``action`` float32 ``[6]``, ``done`` bool, ``scene``, ``demo``, ``step``
and, where the states' poses are known, ``goal`` float32 ``[6]``: the demonstration's last pose (the
goal) relative to the state's camera, as an action (``goal_action``).

Demonstrations for a state policy (``observation="state"``) hold ``state`` and ``next_state``
float32 ``[6]`` in place of the images: what a state group observes there (PROTOCOL.md §3.7), the
motion from the camera to the scene's expert endpoint in mm and rad (``pose_states``).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import torch
from safetensors.numpy import load_file
from scipy.spatial.transform import Rotation
from tensordict import TensorDict
from torch.utils.data import Dataset

from .client import Client
from .motion import ACTION_LIMITS, motion_action


def goal_action(poses: np.ndarray, limits: tuple[float, float] = ACTION_LIMITS) -> np.ndarray:
    """``[T, 6]`` float32: for TUM poses ``[T, 7]`` of one path (world_from_camera, mm), the motion
    from each pose to the last one, as the (unbounded) normalized action that makes it in one step:
    translation in the camera frame and the Euler angles of ``R = Rz(γ)·Ry(β)·Rx(α)``, divided by
    the limits. The label of the auxiliary goal head: it depends on the state alone (benchmark v2's
    goal is the view rule's), where the expert's next action also depends on its path."""
    poses = np.asarray(poses, dtype=np.float64)
    rot = Rotation.from_quat(poses[:, 3:7])  # scipy takes x, y, z, w, as TUM does
    goal_rot, goal_t = rot[-1], poses[-1, :3]
    t = rot.inv().apply(goal_t - poses[:, :3])
    return motion_action(t, rot.inv() * goal_rot, limits).astype(np.float32)


def pose_states(poses: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """``[T, 6]`` float32: a state group's observation at each TUM pose ``[T, 7]`` of a scene whose
    goal (its expert endpoint) is the TUM pose ``goal``: the motion from the camera to the goal,
    in mm and the Euler angles (rad) of the action's convention, as the server computes it."""
    path = np.concatenate([np.asarray(poses, np.float64), np.asarray(goal, np.float64)[None]])
    return goal_action(path, limits=(1.0, 1.0))[:-1]


def _goal_labels(state_pose: np.ndarray, obs: np.ndarray, next_obs: np.ndarray, done: np.ndarray) -> np.ndarray:
    """``goal_action`` of every transition of a shard: each demonstration's goal is the state after
    its last (``done``) transition."""
    goal_state = np.empty(len(obs), dtype=np.int64)
    begin = 0
    for end in np.flatnonzero(np.asarray(done, bool)):
        goal_state[begin : end + 1] = next_obs[end]
        begin = end + 1
    goal_state[begin:] = next_obs[-1] if len(obs) else 0
    out = np.empty((len(obs), 6), np.float32)
    for g in np.unique(goal_state):
        rows = np.flatnonzero(goal_state == g)
        out[rows] = goal_action(np.concatenate([state_pose[obs[rows]], state_pose[g][None]]))[:-1]
    return out


def _pages(client: Client, page: int, **request) -> Iterator[dict]:
    """Every page of a ``demos`` request (``client.demos``), in order, until one comes back empty
    or the total is reached."""
    start, total = 0, None
    while total is None or start < total:
        p = client.demos(start=start, count=page, **request)
        total = p["total"]
        if not p["demos"]:
            return
        yield p
        start += len(p["demos"])


class _DemoIndex:
    """The per-transition arrays of demonstrations that arrive page by page (``from_server``):
    each demo's states are numbered on from the last (``base``), its last state ends it."""

    def __init__(self) -> None:
        self.base = 0
        self.names: list[str] = []
        self.goal_pose: dict[str, np.ndarray] = {}
        self.parts: dict[str, list[np.ndarray]] = {k: [] for k in _INDEX_FIELDS}

    def add(self, d: dict) -> np.ndarray:
        """Numbers one demo of a ``demos`` page; returns its poses (float64 ``[T+1, 7]``)."""
        poses, t = np.array(d["poses"], dtype=np.float64), d["actions"].shape[0]
        if d["scene"] not in self.goal_pose:
            # Scene-major, path 0 first (PROTOCOL.md `demos`): the expert's endpoint is the goal.
            if d["path"] != 0:
                raise RuntimeError(f"the server's demos of {d['scene']} do not begin with the expert's path")
            self.goal_pose[d["scene"]] = poses[-1]
            self.names.append(d["scene"])
        steps = np.arange(t)
        for key, value in (
            ("obs", self.base + steps),
            ("next_obs", self.base + 1 + steps),
            ("action", np.array(d["actions"])),
            ("done", steps == t - 1),
            ("scene", np.full(t, self.names.index(d["scene"]))),
            ("demo", np.full(t, d["path"])),
            ("step", steps),
            ("goal", goal_action(poses)[:t]),
        ):
            self.parts[key].append(value)
        self.base += t + 1
        return poses

    def dataset(self, rgb, depth, state=None) -> "DemoDataset":
        """The dataset of the demos added, over these frames (or states)."""
        cat = {k: np.concatenate(v) for k, v in self.parts.items()}
        return DemoDataset(
            rgb, depth, cat["obs"], cat["next_obs"], cat["action"], cat["done"], cat["scene"], cat["demo"],
            cat["step"], self.names, cat["goal"], self.goal_pose, state=state,
        )  # fmt: skip


_INDEX_FIELDS = ("obs", "next_obs", "action", "done", "scene", "demo", "step", "goal")


class DemoDataset(Dataset):
    """Transitions of expert (and SPTA-augmented) demonstrations, held in memory.

    States are stored once; ``__getitem__`` gathers a transition's two states.

    Attributes:
        rgb: uint8 ``[S, H, W, 3]`` states (None in state demonstrations).
        depth: float32 ``[S, H, W, 1]`` (mm), or None.
        state: float32 ``[S, 6]`` (mm, rad; ``pose_states``) in state demonstrations, else None.
        obs, next_obs: int64 ``[N]`` state indices of each transition.
        action: float32 ``[N, 6]``.
        done: bool ``[N]``: last transition of its demonstration.
        scene, demo, step: int64 ``[N]``.
        scenes: Scene names (``scene`` indexes them).
        goal: float32 ``[N, 6]`` (``goal_action`` of each transition's state), or None.
        goal_pose: ``{scene name: TUM pose [7]}``, the goal (final view) of each scene, where
            known (from the server); labels states that are not the demonstrations' (DAgger).
    """

    def __init__(
        self, rgb, depth, obs, next_obs, action, done, scene, demo, step, scenes, goal=None, goal_pose=None, state=None
    ):
        self.rgb = None if rgb is None else torch.as_tensor(rgb)
        self.depth = None if depth is None else torch.as_tensor(depth, dtype=torch.float32).reshape(*rgb.shape[:3], 1)
        self.state = None if state is None else torch.as_tensor(state, dtype=torch.float32)
        if (self.rgb is None) == (self.state is None):
            raise ValueError("demonstrations hold images (rgb) or states, one of the two")
        self.obs = torch.as_tensor(obs, dtype=torch.int64)
        self.next_obs = torch.as_tensor(next_obs, dtype=torch.int64)
        self.action = torch.as_tensor(action, dtype=torch.float32)
        self.done = torch.as_tensor(done).to(torch.bool)
        self.scene = torch.as_tensor(scene, dtype=torch.int64)
        self.demo = torch.as_tensor(demo, dtype=torch.int64)
        self.step = torch.as_tensor(step, dtype=torch.int64)
        self.scenes = list(scenes)
        self.goal = None if goal is None else torch.as_tensor(goal, dtype=torch.float32)
        self.goal_pose = dict(goal_pose) if goal_pose else None

    @classmethod
    def from_folder(cls, folder: str | Path) -> "DemoDataset":
        """Loads a folder written by ``ecmsim demos`` (format ``ecmsim-demos/1``)."""
        folder = Path(folder)
        index = json.loads((folder / "index.json").read_text())
        if index.get("format") != "ecmsim-demos/1":
            raise ValueError(f"{folder}: format {index.get('format')!r}, expected 'ecmsim-demos/1'")
        parts: dict[str, list[np.ndarray]] = {}
        base = 0
        for shard in index["shards"]:
            t = load_file(str(folder / shard["file"]))
            for k in ("rgb", "depth", "action", "done", "scene", "demo", "step"):
                parts.setdefault(k, []).append(t[k])
            parts.setdefault("obs", []).append(t["obs"] + base)
            parts.setdefault("next_obs", []).append(t["next_obs"] + base)
            parts.setdefault("goal", []).append(_goal_labels(t["state_pose"], t["obs"], t["next_obs"], t["done"]))
            base += t["rgb"].shape[0]
        cat = {k: np.concatenate(v) for k, v in parts.items()}
        return cls(scenes=index["scenes"], **{k: cat[k] for k in cat})

    @classmethod
    def from_server(
        cls,
        client: Client,
        split: str | None = "train",
        scenes: list[str] | None = None,
        rate: int = 32,
        seed: int = 0,
        width: int = 160,
        height: int = 128,
        depth: bool = True,
        page: int = 64,
        observation: str = "images",
    ) -> "DemoDataset":
        """Downloads rendered demonstrations page by page over the protocol (same seeding as files).

        A first pass without observations counts the states, so that the frames are stored once:
        each page is copied into storage allocated for all of them, and the page is dropped
        (the memory held is the dataset plus one page, not the pages and their concatenation).
        ``observation="state"``: no frames are rendered; each state is computed from its pose and
        the scene's expert endpoint (the last pose of its path 0, ``pose_states``)."""
        if observation == "state":
            return cls._states_from_server(client, split, scenes, rate, seed, page)
        req = {
            "split": None if scenes else split,
            "scenes": scenes,
            "rate": rate,
            "seed": seed,
            "width": width,
            "height": height,
            "depth": "float32" if depth else "none",
        }
        states = sum(d["poses"].shape[0] for p in _pages(client, page, observations=False, **req) for d in p["demos"])
        rgb = np.empty((states, height, width, 3), np.uint8)
        dep = np.empty((states, height, width, 1), np.float32) if depth else None
        index = _DemoIndex()
        for p in _pages(client, page, observations=True, **req):
            n, base = p["rgb"].shape[0], index.base
            if base + n > states or n != sum(d["poses"].shape[0] for d in p["demos"]):
                raise RuntimeError(f"the server's demonstrations changed while they were downloaded ({states} states)")
            rgb[base : base + n] = p["rgb"]
            if dep is not None:
                dep[base : base + n] = p["depth"].reshape(n, height, width, 1)
            for d in p["demos"]:
                index.add(d)
        if index.base != states:
            raise RuntimeError(
                f"the server's demonstrations changed while they were downloaded ({index.base} of {states})"
            )
        return index.dataset(rgb, dep)

    @classmethod
    def _states_from_server(cls, client: Client, split, scenes, rate: int, seed: int, page: int) -> "DemoDataset":
        """:meth:`from_server` for a state policy: one pass of poses, no frames."""
        req = {"split": None if scenes else split, "scenes": scenes, "rate": rate, "seed": seed, "depth": "none"}
        index, states = _DemoIndex(), []
        for p in _pages(client, page, observations=False, **req):
            for d in p["demos"]:
                poses = index.add(d)
                states.append(pose_states(poses, index.goal_pose[d["scene"]]))
        return index.dataset(None, None, state=np.concatenate(states))

    def _masked(self, m: torch.Tensor, scene: torch.Tensor, scenes: list[str], goal_pose) -> "DemoDataset":
        """The transitions where ``m`` holds (states kept as they are), with their scene indices
        ``scene`` into ``scenes``."""
        return DemoDataset(
            self.rgb, self.depth, self.obs[m], self.next_obs[m], self.action[m], self.done[m], scene, self.demo[m],
            self.step[m], scenes, None if self.goal is None else self.goal[m], goal_pose, self.state,
        )  # fmt: skip

    def subset(self, scenes: list[str]) -> "DemoDataset":
        """The transitions of some scenes only (states kept as they are, names re-indexed)."""
        keep_names = [s for s in self.scenes if s in set(scenes)]
        old = torch.tensor([keep_names.index(s) if s in keep_names else -1 for s in self.scenes])
        m = old[self.scene] >= 0
        goal_pose = None if self.goal_pose is None else {k: v for k, v in self.goal_pose.items() if k in keep_names}
        return self._masked(m, old[self.scene[m]], keep_names, goal_pose)

    def expert_paths(self) -> "DemoDataset":
        """The transitions of the expert's own paths (path 0 of each scene), without the SPTA paths
        and the added states (states kept as they are)."""
        m = self.demo == 0
        return self._masked(m, self.scene[m], self.scenes, self.goal_pose)

    def with_states(self, rgb, depth, action, scene: list[str], goal=None) -> "DemoDataset":
        """A copy with single states added, each with its action label (DAgger's: states the
        policy visited, labelled by the expert). Each is a transition to itself, not ``done``,
        ``demo`` = −1. ``scene`` names them (new names are added); ``goal`` labels them where
        this dataset has goal labels; ``depth`` is ``[K, H, W]`` or ``[K, H, W, 1]``."""
        block = {"rgb": rgb, "depth": depth, "action": action, "scene": scene, "goal": goal}
        return self.with_state_blocks([block], len(action))

    def with_state_blocks(self, blocks: Iterable[dict], count: int) -> "DemoDataset":
        """:meth:`with_states` for ``count`` states that arrive in blocks (dicts with its
        arguments as keys; DART's rollouts, one at a time). The states are written into storage
        allocated once, so that an addition costs its own size once, not the copies of
        concatenating it first; a generator of blocks is never held whole. Raises ValueError when
        the blocks hold other than ``count`` states, or lack (or add) depth or goal labels the
        dataset has (or lacks)."""
        if self.rgb is None:
            raise ValueError("states are added to image demonstrations only (closed-loop and DART render them)")
        s0 = int(self.rgb.shape[0])
        rgb = torch.empty((s0 + count, *self.rgb.shape[1:]), dtype=self.rgb.dtype)
        rgb[:s0] = self.rgb
        dep = None
        if self.depth is not None:
            dep = torch.empty((s0 + count, *self.depth.shape[1:]), dtype=torch.float32)
            dep[:s0] = self.depth
        actions, names, goals, k = [], [], [], 0
        for block in blocks:
            if (self.goal is None) != (block.get("goal") is None):
                raise ValueError("added states need goal labels exactly when the dataset has them")
            if (self.depth is None) != (block.get("depth") is None):
                raise ValueError("added states need depth exactly when the dataset has it")
            n = len(block["action"])
            if k + n > count:
                raise ValueError(f"more than the {count} states announced were added")
            rgb[s0 + k : s0 + k + n] = torch.as_tensor(block["rgb"])
            if dep is not None:
                dep[s0 + k : s0 + k + n] = torch.as_tensor(block["depth"], dtype=torch.float32).reshape(
                    n, *dep.shape[1:]
                )
            actions.append(torch.as_tensor(block["action"], dtype=torch.float32).reshape(n, -1))
            names.extend(block["scene"])
            if self.goal is not None:
                goals.append(torch.as_tensor(block["goal"], dtype=torch.float32).reshape(n, -1))
            k += n
        if k != count:
            raise ValueError(f"{k} states added where {count} were announced")
        scenes = list(self.scenes) + [s for s in dict.fromkeys(names) if s not in self.scenes]
        idx, position = torch.arange(s0, s0 + count), {s: i for i, s in enumerate(scenes)}
        return DemoDataset(
            rgb,
            dep,
            torch.cat([self.obs, idx]),
            torch.cat([self.next_obs, idx]),
            torch.cat([self.action, *actions]),
            torch.cat([self.done, torch.zeros(count, dtype=torch.bool)]),
            torch.cat([self.scene, torch.tensor([position[s] for s in names], dtype=torch.int64)]),
            torch.cat([self.demo, torch.full((count,), -1, dtype=torch.int64)]),
            torch.cat([self.step, torch.zeros(count, dtype=torch.int64)]),
            scenes,
            None if self.goal is None else torch.cat([self.goal, *goals]),
            self.goal_pose,
        )

    def __len__(self) -> int:
        return int(self.action.shape[0])

    def __getitem__(self, i):
        o, n = self.obs[i], self.next_obs[i]
        seen = "state" if self.rgb is None else "rgb"
        store = self.state if self.rgb is None else self.rgb
        item = {
            seen: store[o],
            f"next_{seen}": store[n],
            "action": self.action[i],
            "done": self.done[i],
            "scene": self.scene[i],
            "demo": self.demo[i],
            "step": self.step[i],
        }
        if self.depth is not None:
            item["depth"], item["next_depth"] = self.depth[o], self.depth[n]
        if self.goal is not None:
            item["goal"] = self.goal[i]
        return item

    def as_tensordict(self) -> TensorDict:
        """Every transition as one TensorDict (TorchRL layout: ``next`` holds the next state)."""
        idx = torch.arange(len(self))
        item = self[idx]
        seen = "state" if self.rgb is None else "rgb"
        td = {
            seen: item[seen],
            "action": item["action"],
            "scene": item["scene"],
            "demo": item["demo"],
            "step": item["step"],
            **({"goal": item["goal"]} if self.goal is not None else {}),
            "next": {seen: item[f"next_{seen}"], "done": item["done"].unsqueeze(-1)},
        }
        if self.depth is not None:
            td["depth"] = item["depth"]
            td["next"]["depth"] = item["next_depth"]
        return TensorDict(td, batch_size=[len(self)])

    def replay_buffer(self, batch_size: int = 64, seed: int | None = None):
        """A TorchRL ``TensorDictReplayBuffer`` holding every transition, sampling uniformly."""
        rb = uniform_buffer(len(self), batch_size, seed)
        rb.extend(self.as_tensordict())
        return rb


def uniform_buffer(capacity: int, batch_size: int, seed: int | None = None):
    """An empty TorchRL ``TensorDictReplayBuffer`` of ``capacity`` entries (first in, first out
    once full) that samples ``batch_size`` of them uniformly, by a generator seeded with ``seed``
    (torch's global one when None)."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import RandomSampler

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), sampler=RandomSampler(), batch_size=batch_size)
    if seed is not None:
        rb.set_rng(torch.Generator().manual_seed(seed))
    return rb
