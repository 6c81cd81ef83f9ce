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
(``states.py``). Both learners, ours and imitation's, get the same scaling.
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
from states import observe, path_states  # noqa: E402

OBSERVATION_SPACE = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
ACTION_SPACE = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)


class StateVecEnv(VecEnv):
    """``num_envs`` episodes at once in one server state group, with same-step autoreset, as SB3
    expects: an ended env's reply already holds the next episode's first state, and its last
    one goes to ``info["terminal_observation"]``. ``TimeLimit.truncated`` marks a 16-step cut, so
    that PPO bootstraps there and not at a success or an exit from the scene."""

    def __init__(self, client: Client, num_envs: int, split: str = "train", seed: int = 0,
                 width: int = 160, height: int = 128):  # fmt: skip
        self.group: Group = client.create_group(
            num_envs, split=split, width=width, height=height, depth="none", observation="state",
            autoreset="same_step", seed=seed,
        )  # fmt: skip
        self._seed = seed
        self._actions: np.ndarray | None = None
        super().__init__(num_envs, OBSERVATION_SPACE, ACTION_SPACE)

    def reset(self) -> np.ndarray:
        r = self.group.reset(seed=self._seed)
        self._seed = None  # SB3 resets once; a later reset goes on with the episode stream
        return observe(r.state)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.clip(np.asarray(actions, np.float32), -1.0, 1.0)

    def step_wait(self):
        r: StepResult = self.group.step(self._actions)
        obs = observe(r.state)
        dones = np.asarray(r.terminated | r.truncated)
        infos = [{"success": bool(r.info["success"][i])} for i in range(self.num_envs)]
        if r.final_envs is not None:
            finals = observe(r.final_state)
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
    each with its expert path and ``rate`` SPTA paths drawn with ``seed``."""

    def __init__(self, scenes: int = 0, rate: int = 32, seed: int = 0):
        self.scenes, self.rate, self.seed = int(scenes), int(rate), int(seed)

    def as_dict(self) -> dict:
        return {"scenes": self.scenes, "rate": self.rate, "seed": self.seed}


def demonstrations(client: Client, spec: DemoSpec) -> list:
    """Imitation's ``Trajectory`` list of the demonstrations ``spec`` names, paged from the
    server's ``demos`` (the paper's SPTA data, or the expert's paths alone): every state as
    :func:`path_states` sees it, with each scene's goal the last pose of its expert path."""
    from imitation.data.types import Trajectory

    names = client.info()["splits"]["train"]
    names = names[: spec.scenes] if spec.scenes else names
    out, goal = [], {}
    start = 0
    while True:
        page = client.demos(scenes=names, rate=spec.rate, seed=spec.seed, start=start, count=64)
        for d in page["demos"]:
            if d["path"] == 0:
                goal[d["scene"]] = np.array(d["poses"][-1])
            obs = path_states(d["poses"], goal[d["scene"]])
            out.append(Trajectory(obs=obs, acts=np.array(d["actions"], np.float32), infos=None, terminal=True))
        start += len(page["demos"])
        if not page["demos"] or start >= page["total"]:
            return out


def evaluate_policy(client: Client, act, split: str = "val", episodes: int = 20, seed: int = 12345) -> dict:
    """agents-py's evaluation (``illc.evaluate.evaluate``) of ``act(obs [N, 6]) → actions [N, 6]``
    in a state group: the same starts, metrics and ``eval.json`` layout as ``illc eval``."""
    from ecmsim_agents.illc.evaluate import evaluate

    return evaluate(
        client, lambda r, group: act(observe(r.state)), split=split, episodes=episodes, seed=seed,
        observation="state", show=False,
    )  # fmt: skip
