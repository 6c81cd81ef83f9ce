"""ECMSim for the `imitation` library: a Stable-Baselines3 VecEnv over one state group, the
paper's demonstrations as imitation's trajectories, and agents-py's evaluation.

The referee's venv holds gymnasium 0.29 (imitation 1.0.1 pins it), and agents-py's package
``__init__`` imports its gymnasium-1 envs (``AutoresetMode``, which 0.29 lacks). So
:func:`agents` loads the package's modules without that ``__init__``: the protocol client, the
wire format, the motion convention, the metrics and ``illc.evaluate`` need numpy, msgpack, zenoh,
scipy, torch and tqdm alone. The referee thus talks to the server with the learner's own client
and is scored by the learner's own evaluation, from the same canonical starts.

Observations are a state group's (PROTOCOL.md §3.7): the goal's pose relative to the camera,
divided by the action limits (1.5 mm, 3°), so that a policy sees the goal in action units
(``states.py``). Both learners, ours and imitation's, get the same scaling. Or, in image mode,
an image group's RGB-D as one ``[4, H, W]`` uint8 image, channels first: RGB, then depth at
``DEPTH_MAX_MM / 255`` mm a level (≈ 1 mm; 0 = no point). uint8 because imitation's CNN reward
nets and SB3's CNN policy take image spaces only (they divide by 255 themselves); channels first
so that neither transposes.
"""

from __future__ import annotations

import os
import sys
import types
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as agents-py's __init__ does, before torch
SRC = Path(__file__).resolve().parents[2] / "agents-py" / "src"


def agents() -> types.ModuleType:
    """The ``ecmsim_agents`` package, registered without running its ``__init__``: its submodules
    import as usual (``ecmsim_agents.client``, ``ecmsim_agents.illc.evaluate``)."""
    pkg = sys.modules.get("ecmsim_agents")
    if pkg is None:
        pkg = types.ModuleType("ecmsim_agents")
        pkg.__path__ = [str(SRC / "ecmsim_agents")]
        sys.modules["ecmsim_agents"] = pkg
    return pkg


agents()
from ecmsim_agents.client import Client, Group, StepResult  # noqa: E402
from states import demo_pages, observe, path_states  # noqa: E402

OBSERVATION_SPACE = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
ACTION_SPACE = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
OBSERVATIONS = ("state", "images")
DEPTH_MAX_MM = 256.0
"""The depth that image mode's uint8 depth shows as 255 (agents-py's ``depth="uint8"`` default)."""


def check_observation(observation: str) -> None:
    """A ValueError unless ``observation`` is one of :data:`OBSERVATIONS`."""
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation {observation!r}: expected one of {', '.join(OBSERVATIONS)}")


def image_space(width: int, height: int) -> gym.spaces.Box:
    """Image mode's observation space: RGB-D, ``[4, height, width]`` uint8."""
    return gym.spaces.Box(0, 255, (4, height, width), np.uint8)


def image_obs(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """An image group's ``[N, H, W, 3]`` RGB and ``[N, H, W]`` depth (mm) as image mode's
    ``[N, 4, H, W]`` uint8 observations."""
    d = np.clip(np.rint(np.asarray(depth, np.float32) * (255.0 / DEPTH_MAX_MM)), 0, 255).astype(np.uint8)
    rgbd = np.concatenate([np.asarray(rgb, np.uint8), d[..., None]], axis=-1)
    return np.ascontiguousarray(rgbd.transpose(0, 3, 1, 2))


class GroupVecEnv(VecEnv):
    """``num_envs`` episodes at once in one server group (a state group, or an image group with
    float32 depth in image mode), with same-step autoreset, as SB3 expects: an ended env's reply
    already holds the next episode's first observation, and its last one goes to
    ``info["terminal_observation"]``. ``TimeLimit.truncated`` marks a 16-step cut, so that PPO
    bootstraps there and not at a success or an exit from the scene."""

    def __init__(self, client: Client, num_envs: int, split: str = "train", seed: int = 0,
                 width: int = 160, height: int = 128, observation: str = "state"):  # fmt: skip
        check_observation(observation)
        self.state = observation == "state"
        self.group: Group = client.create_group(
            num_envs, split=split, width=width, height=height, depth="none" if self.state else "float32",
            observation=observation, autoreset="same_step", seed=seed,
        )  # fmt: skip
        self._seed = seed
        self._actions: np.ndarray | None = None
        space = OBSERVATION_SPACE if self.state else image_space(width, height)
        super().__init__(num_envs, space, ACTION_SPACE)

    def observe(self, state, rgb, depth) -> np.ndarray:
        """A reply's (or its ended envs') observations."""
        return observe(state) if self.state else image_obs(rgb, depth)

    def reset(self) -> np.ndarray:
        r = self.group.reset(seed=self._seed)
        self._seed = None  # SB3 resets once; a later reset goes on with the episode stream
        return self.observe(r.state, r.rgb, r.depth)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(np.asarray(actions, np.float32), -1.0, 1.0)

    def step_wait(self):
        r: StepResult = self.group.step(self._actions)
        obs = self.observe(r.state, r.rgb, r.depth)
        dones = np.asarray(r.terminated | r.truncated)
        infos = [{"success": bool(r.info["success"][i])} for i in range(self.num_envs)]
        if r.final_envs is not None:
            finals = self.observe(r.final_state, r.final_rgb, r.final_depth)
            for row, i in enumerate(np.asarray(r.final_envs)):
                infos[i]["terminal_observation"] = finals[row]
                infos[i]["TimeLimit.truncated"] = bool(r.truncated[i] and not r.terminated[i])
        return obs, np.array(r.reward, np.float32), dones, infos

    def close(self) -> None:
        self.group.close()

    # SB3's VecEnv interface for wrapped sub-envs; the group has none to reach into.
    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise NotImplementedError("a server group has no sub-env objects")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))


class DemoSpec:
    """Which demonstrations a run learns from: the first ``scenes`` training scenes (0 = all),
    each with its expert path and ``rate`` SPTA paths drawn with ``seed``; in image mode, with
    every state rendered at ``width`` × ``height``."""

    def __init__(self, scenes: int = 0, rate: int = 32, seed: int = 0, observation: str = "state",
                 width: int = 80, height: int = 64):  # fmt: skip
        check_observation(observation)
        self.scenes, self.rate, self.seed = int(scenes), int(rate), int(seed)
        self.observation, self.width, self.height = observation, int(width), int(height)

    def as_dict(self) -> dict:
        return {"scenes": self.scenes, "rate": self.rate, "seed": self.seed}


def demo_paths(client: Client, spec: DemoSpec) -> list[tuple[np.ndarray, np.ndarray]]:
    """The demonstrations ``spec`` names as ``(observations [T + 1, …], actions [T, 6])``, paged
    from the server's ``demos`` (the paper's SPTA data, or the expert's paths alone). A state is
    what :func:`path_states` computes, with each scene's goal the last pose of its expert path; an
    image is the server's rendering of the state, as :func:`image_obs` makes a step's."""
    images = spec.observation == "images"
    names = client.info()["splits"]["train"]
    names = names[: spec.scenes] if spec.scenes else names
    out, goal = [], {}
    request = {"scenes": names, "rate": spec.rate, "seed": spec.seed}
    if images:
        request.update(observations=True, width=spec.width, height=spec.height, depth="float32")
    for page in demo_pages(client, count=64, **request):
        frame = 0
        for d in page["demos"]:
            acts = np.array(d["actions"], np.float32)
            if images:
                n = len(d["poses"])
                obs = image_obs(page["rgb"][frame : frame + n], page["depth"][frame : frame + n])
                frame += n
            else:
                if d["path"] == 0:
                    goal[d["scene"]] = np.array(d["poses"][-1])
                obs = path_states(d["poses"], goal[d["scene"]])
            out.append((obs, acts))
    return out


def demonstrations(client: Client, spec: DemoSpec) -> list:
    """:func:`demo_paths` as imitation's ``Trajectory`` list."""
    from imitation.data.types import Trajectory

    return [Trajectory(obs=obs, acts=acts, infos=None, terminal=True) for obs, acts in demo_paths(client, spec)]


def evaluate_policy(client: Client, act, split: str = "val", episodes: int = 20, seed: int = 12345,
                    observation: str = "state", width: int = 160, height: int = 128) -> dict:  # fmt: skip
    """agents-py's evaluation (``illc.evaluate.evaluate``) of ``act(obs) → actions [N, 6]`` on
    the referee's observations (a state group's, or image mode's at ``width`` × ``height``): the
    same starts, metrics and ``eval.json`` layout as ``illc eval``."""
    from ecmsim_agents.illc.evaluate import evaluate

    if observation == "state":
        policy = lambda r, group: act(observe(r.state))  # noqa: E731
    else:
        policy = lambda r, group: act(image_obs(r.rgb, r.depth))  # noqa: E731
    return evaluate(
        client, policy, split=split, episodes=episodes, seed=seed, observation=observation, show=False,
        width=width, height=height, depth=observation == "images",
    )  # fmt: skip
