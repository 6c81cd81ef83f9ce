"""The paper's evaluation on unseen scenes: SR, action efficiency and steps per scene, mean ± std
across scenes (Table II/III).

Starts do not depend on the policy or the batch: episode k of scene S starts at the server's
canonical evaluation start for (seed, S, k) (``reset`` with ``episodes``, PROTOCOL.md), the same
start ``ecmsim expert --seed`` uses. An episode succeeds when the step that ends it has
``info.success`` (which the server gives precedence over out-of-scene).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ..client import Client
from ..metrics import Episode, metrics, summarize
from .nets import ActorCritic
from .progress import bar

Policy = Callable[[object, object], np.ndarray]


def result_obs(result, net: ActorCritic) -> dict:
    """A step or reset result's observation as ``net`` reads it (its ``obs_keys``)."""
    if net.observation == "state":
        if result.state is None:
            raise ValueError("a state policy needs a state group (observation='state')")
        return {"state": torch.as_tensor(np.array(result.state))}
    depth = torch.as_tensor(np.array(result.depth)).unsqueeze(-1) if net.use_depth else None
    return {"rgb": torch.as_tensor(np.array(result.rgb)), "depth": depth}


def net_policy(net: ActorCritic) -> Policy:
    """The deterministic policy ``tanh(μ(s))`` of a network."""

    def act(result, group) -> np.ndarray:
        with torch.no_grad():
            a, *_ = net.act(result_obs(result, net), deterministic=True)
        return a.numpy()

    return act


def goal_head_policy(net: ActorCritic) -> Policy:
    """The auxiliary goal head used as a servo instead of the action head: one straight step
    towards the goal it predicts (the whole motion when every component is within the limits, else
    the motion scaled down until its largest component is 1). A probe of how much of the task the
    head has learned; the Euler angles are scaled linearly, which for 3° steps is the servo's
    rotation-vector scaling to within a small fraction of a degree."""
    if net.goal is None:
        raise ValueError("the network has no goal head (train with bc.goal_coef > 0)")

    def act(result, group) -> np.ndarray:
        with torch.no_grad():
            g = net.goal(net.features(result_obs(result, net)))
        return (g / g.abs().amax(1, keepdim=True).clamp(min=1.0)).numpy()

    return act


def expert_policy(result, group) -> np.ndarray:
    """The server's expert."""
    return group.expert()


def random_policy_factory(seed: int) -> Policy:
    """Uniform random actions in [-1, 1]."""
    rng = np.random.default_rng(seed)
    return lambda result, group: rng.uniform(-1, 1, (group.num_envs, 6)).astype(np.float32)


def _state(r, group, i: int, values: np.ndarray | None) -> dict:
    """What a recording keeps of env ``i``'s state in ``r`` (``values``: the critic's, per env)."""
    return {
        "pose": np.array(r.info["pose"][i]),
        "rgb": np.array(r.rgb[i]),
        "depth": None if r.depth is None else np.array(r.depth[i]),
        "intrinsics": group.intrinsics[int(r.info["scene"][i])],
        "position_error_mm": float(r.info["position_error_mm"][i]),
        "rotation_error_deg": float(r.info["rotation_error_deg"][i]),
        "value": None if values is None else float(values[i]),
    }


def evaluate(
    client: Client,
    policy: Policy,
    split: str = "test",
    episodes: int = 50,
    num_envs: int = 64,
    width: int = 160,
    height: int = 128,
    depth: bool = True,
    seed: int = 12345,
    trace: bool = False,
    scenes: list[str] | None = None,
    show: bool = True,
    record=None,
    values=None,
    rewards=None,
    observation: str = "images",
) -> dict:
    """Runs ``episodes`` episodes in every scene of ``split`` (or of ``scenes``, a list of names);
    returns per-scene and overall metrics (and, with ``trace``, every episode's poses). ``show``:
    a progress bar. ``record``: an :class:`~ecmsim_agents.viewer.EpisodeRecorder` that logs some
    episodes to rerun, with ``values(result)`` (the critic's value per env) and
    ``rewards(before, actions, after)`` (the discriminator's reward per env) when given.
    ``observation="state"``: a state group (PROTOCOL.md §3.7; ``result.state``, no images), whose
    episodes are an image group's of the same size, and whose result says so."""
    names = list(scenes) if scenes else client.info()["splits"][split]
    jobs = [(s, k) for s in names for k in range(episodes)]
    outcomes: dict[tuple[str, int], Episode] = {}
    traces = []
    with (
        client.create_group(
            min(num_envs, len(jobs)),
            scenes=names,
            width=width,
            height=height,
            depth="float32" if depth and observation == "images" else "none",
            observation=None if observation == "images" else observation,
            # Finished envs restart by themselves and run on uncounted until their wave ends.
            autoreset="next_step",
        ) as group,
        bar(len(jobs), f"eval {split}", "episode", disable=not show) as progress,
    ):
        n = group.num_envs
        for start in range(0, len(jobs), n):
            batch = jobs[start : start + n]
            # Envs beyond the last job repeat the first one; their episodes are not counted.
            padded = [batch[i] if i < len(batch) else batch[0] for i in range(n)]
            scenes = [s for s, _ in padded]
            r = group.reset(seed=seed, scenes=scenes, episodes=[k for _, k in padded])
            start_pos = np.array(r.info["pose"][:, :3])
            poses = [[np.array(r.info["pose"][i])] for i in range(n)]
            active = np.ones(n, bool)
            if record is not None:
                v = None if values is None else values(r)
                for i, (s, k) in enumerate(batch):
                    if record.start(i, s, k):
                        record.add(i, **_state(r, group, i, v))
            while active.any():
                a = np.array(policy(r, group), dtype=np.float32)  # a writable copy
                a[~active] = 0.0
                before, r = r, group.step(a)
                done = np.array(r.terminated | r.truncated)
                v = None if record is None or values is None else values(r)
                d = None if record is None or rewards is None else rewards(before, a, r)
                for i in np.flatnonzero(active):
                    poses[i].append(np.array(r.info["pose"][i]))
                    if record is not None:
                        extra = {} if d is None else {"disc_reward": float(d[i])}
                        record.add(i, action=a[i], reward=float(r.reward[i]), **extra, **_state(r, group, i, v))
                        if done[i]:
                            record.end(i, bool(r.info["success"][i]))
                    if done[i]:
                        active[i] = False
                        if i < len(batch):
                            progress.update()
                            outcomes[padded[i]] = Episode(
                                success=bool(r.info["success"][i]),
                                steps=int(r.info["steps"][i]),
                                start=start_pos[i].tolist(),
                                end=np.array(r.info["pose"][i][:3]).tolist(),
                            )
                            if trace:
                                traces.append({"scene": scenes[i], "poses": np.array(poses[i]).tolist()})
    per_scene = {s: [outcomes[(s, k)] for k in range(episodes)] for s in names}
    scene_metrics = {s: metrics(eps) for s, eps in per_scene.items()}
    out = {
        "split": split,
        # What the policy saw: a state group's result (PROTOCOL.md §3.7) never joins an image table.
        "observation": group.observation,
        "episodes_per_scene": episodes,
        "per_scene": {s: m.as_dict() for s, m in scene_metrics.items()},
        # Episode k of each scene, in order: (success, steps), comparable with `ecmsim expert --json`.
        "episodes": {s: [[e.success, e.steps] for e in eps] for s, eps in per_scene.items()},
        "summary": summarize(list(scene_metrics.values())).as_dict(),
    }
    if trace:
        out["traces"] = traces
    return out


TABLE_METRICS = ("success_rate", "action_efficiency", "steps")


def _cells(summary: dict) -> str:
    """``mean ± std`` of each of ``TABLE_METRICS``, as table cells."""
    return " | ".join(f"{summary[k]['mean']:.2f} ± {summary[k]['std']:.2f}" for k in TABLE_METRICS)


def markdown_row(name: str, result: dict) -> str:
    """One table row: SR (%), a_eff (mm/step), steps, as mean ± std across scenes."""
    return f"| {name} | {_cells(result['summary'])} |"


TABLE_HEADER = "| method | SR (%) | a_eff (mm/step) | steps |\n|---|---|---|---|"

RUNS_HEADER = "| method | runs | SR per run (%) | SR (%) | a_eff (mm/step) | steps |\n|---|---|---|---|---|---|"


def across_runs(results: list[dict]) -> dict:
    """Mean and sample std (0 for one run) across runs (seeds) of each run's across-scene mean SR,
    a_eff and steps, with the per-run SRs: the spread of training, not of scenes."""
    out: dict = {"runs": len(results)}
    for key in TABLE_METRICS:
        v = np.array([r["summary"][key]["mean"] for r in results], dtype=float)
        v = v[np.isfinite(v)]
        out[key] = {
            "mean": float(v.mean()) if len(v) else float("nan"),
            "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
        }
    out["success_rate_per_run"] = [float(r["summary"]["success_rate"]["mean"]) for r in results]
    return out


def runs_row(name: str, results: list[dict]) -> str:
    """One row of the across-runs table (``RUNS_HEADER``)."""
    a = across_runs(results)
    per_run = ", ".join(f"{x:.2f}" for x in a["success_rate_per_run"])
    return f"| {name} | {a['runs']} | {per_run} | {_cells(a)} |"


def write_eval(result: dict, path: Path, name: str) -> None:
    """Writes ``eval.json`` and ``eval.md`` (per-scene table and the summary row)."""
    path.mkdir(parents=True, exist_ok=True)
    (path / "eval.json").write_text(json.dumps(result, indent=2))
    lines = [f"# {name} on the {result['split']} split ({result['episodes_per_scene']} episodes per scene)", ""]
    lines += ["| scene | SR (%) | a_eff (mm/step) | steps |", "|---|---|---|---|"]
    for scene, m in result["per_scene"].items():
        eff = "–" if m["action_efficiency"] is None else f"{m['action_efficiency']:.2f}"
        lines.append(f"| {scene} | {m['success_rate']:.1f} | {eff} | {m['steps']:.2f} |")
    lines += ["", TABLE_HEADER, markdown_row(name, result), ""]
    (path / "eval.md").write_text("\n".join(lines))
