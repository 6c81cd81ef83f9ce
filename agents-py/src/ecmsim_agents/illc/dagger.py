"""Closed-loop SPTA (``--algo closed-loop``, ours): DAgger (Ross, Gordon & Bagnell 2011) whose
expert is the served one, SPTA planned from the learner's own state.

The server's expert (``episode::expert_action``) plans the SPTA path from the current pose to the
demonstration's waypoints and takes its first step: the same rule that makes SPTA's augmented
demonstrations from random starts, applied at the states the policy visits instead. Its labels
are a function of the recorded trajectory and the simulator's pose, nothing a recording lacks
(docs/decisions.md, "Closed-loop SPTA"), but they are labels on the learner's states, which the
paper's methods never have: hence a method, and a table row, of its own.

Each round rolls out the current deterministic policy on the training scenes (β = 0: the prior
already stands for DAgger's expert-only first round), labels every visited state with the
server's expert action (``expert``) and, when the net has a goal head, with the goal relative to
the camera (``demos.goal_action``), adds them to the data and refits on all of it. With a
validation function the best round is kept (the prior counts as round 0); with
``rounds.average_last`` the mean of the last rounds' weights is kept instead.
"""

from __future__ import annotations

import copy
from collections import deque
from collections.abc import Callable

import numpy as np

from ..client import Client
from ..demos import DemoDataset, goal_action
from .bc import RoundAverage, mean_state, train_bc
from .evaluate import net_policy
from .nets import ActorCritic
from .presets import Config


def collect_size(cfg: Config) -> int:
    """How many states one :func:`collect` returns: ``cfg.rollout.num_envs × cfg.rollout.steps``."""
    return cfg.rollout.num_envs * cfg.rollout.steps


def collect(
    client: Client,
    net: ActorCritic | None,
    cfg: Config,
    scenes: list[str],
    seed: int,
    goal_pose: dict | None,
) -> dict:
    """:func:`collect_size` states visited by the deterministic policy (episodes
    restart as they end), each with the expert's action there: ``rgb``, ``depth`` (or None),
    ``action``, ``policy_action`` (what the policy did there), ``scene`` (names) and, with
    ``goal_pose``, ``goal``."""
    policy = net_policy(net)
    rgb, depth, action, acted, names, goal = [], [], [], [], [], []
    with client.env_group(
        cfg.rollout.num_envs,
        split=None,
        scenes=scenes,
        width=cfg.net.width,
        height=cfg.net.height,
        depth=cfg.net.use_depth,
        max_steps=None,
        autoreset="next_step",
        seed=seed,
    ) as group:
        result = group.reset()
        for _ in range(cfg.rollout.steps):
            # Envs that ended on the last step restart on this one and ignore its action; their
            # frame is still a state the policy reached, and the expert labels it.
            expert = group.expert()
            rgb.append(np.array(result.rgb))
            if cfg.net.use_depth:
                depth.append(np.array(result.depth))
            action.append(expert)
            here = [group.scenes[int(k)] for k in result.info["scene"]]
            names.extend(here)
            if goal_pose is not None:
                poses = np.asarray(result.info["pose"], dtype=np.float64)
                goal.append(
                    np.stack([goal_action(np.stack([p, goal_pose[s]]))[0] for p, s in zip(poses, here, strict=True)])
                )
            acted.append(policy(result, group))
            result = group.step(acted[-1])
    return {
        "rgb": np.concatenate(rgb),
        "depth": np.concatenate(depth) if cfg.net.use_depth else None,
        "action": np.concatenate(action).astype(np.float32),
        "policy_action": np.concatenate(acted),
        "scene": names,
        "goal": np.concatenate(goal) if goal_pose is not None else None,
    }


def check_settings(cfg: Config, rounds: int) -> None:
    """Refuses closed-loop settings that cannot run: negative ``rounds``, ``rounds.epochs`` < 1, a
    negative ``rounds.average_last``, or ``rounds.snapshots`` outside 1..``rounds``. ``illc train``
    calls it before BC, so that a bad value fails in seconds, not after the prior is trained."""
    if rounds < 0 or cfg.rounds.epochs < 1:
        raise ValueError(f"rounds.count={rounds}, rounds.epochs={cfg.rounds.epochs}: need ≥ 0 and ≥ 1")
    if cfg.rounds.average_last < 0:
        raise ValueError(f"rounds.average_last={cfg.rounds.average_last}: need ≥ 0 (0 = keep the best validated round)")
    outside = [r for r in cfg.rounds.snapshots if not 1 <= r <= rounds]
    if outside:
        raise ValueError(
            f"rounds.snapshots={cfg.rounds.snapshots}: rounds {outside} are not among this run's 1..{rounds}"
        )


def train_dagger(
    cfg: Config,
    net: ActorCritic,
    demos: DemoDataset,
    client: Client,
    scenes: list[str],
    validate: Callable[[ActorCritic], float] | None = None,
    log=None,
    snapshots: dict[int, dict] | None = None,
) -> list[dict]:
    """``cfg.rounds.count`` rounds of collect, aggregate and refit (``cfg.rounds.epochs`` epochs
    over all the data, the BC settings of ``cfg``). Returns one row per round: ``round``,
    ``states`` (added in all), ``expert_gap`` (mean |policy − expert| action difference in the
    round's new states, before refitting), ``mse`` (of the refit) and ``val`` when the rounds are
    validated. ``snapshots``, when given, maps rounds to the weights that would be kept had the run
    stopped there (filled in for the keys ``cfg.rounds.snapshots`` names): with the average, the
    mean of the last ``rounds.average_last`` rounds up to there, which is what a run of that many
    rounds keeps, since no round depends on how many follow it.

    With ``cfg.rounds.average_last`` > 0 the net ends as the mean of the last rounds' weights (all
    of them when there are fewer), which no validation chooses: the rounds are not validated, and
    ``validate`` scores the mean once, at the end (a last row, ``round`` = ``"mean"``). Otherwise
    the best validated round is kept (the prior counting as round 0; the last without
    ``validate``)."""
    rounds = cfg.rounds.count
    check_settings(cfg, rounds)
    use_goal = cfg.bc.goal_coef > 0
    if use_goal and demos.goal_pose is None:
        raise ValueError("DAgger with the goal head needs the scenes' goal poses (demonstrations from a server)")
    data = demos
    if not use_goal and demos.goal is not None:
        data = copy.copy(demos)  # without the goal labels no loss reads (the states are shared)
        data.goal = None
    rows: list[dict] = []
    # The average is tracked beside the rounds; their rollouts always use the current weights.
    swa = RoundAverage(rounds, cfg.rounds.average_last) if cfg.rounds.average_last > 0 else None
    # The last rounds' weights, for the snapshots of shorter runs' averages.
    recent: deque[dict] = deque(maxlen=max(cfg.rounds.average_last, 1))
    per_round = validate if swa is None else None
    best = (per_round(net), copy.deepcopy(net.state_dict()), 0) if per_round else None
    if best and log:
        log(f"[closed-loop] validation SR of the prior {best[0]:.2f}%")
    for r in range(1, rounds + 1):
        new = collect(client, net, cfg, scenes, cfg.seed * 1000 + r, demos.goal_pose if use_goal else None)
        gap = float(np.abs(new["policy_action"] - new["action"]).mean())
        data = data.with_states(
            new["rgb"], new["depth"], new["action"], new["scene"], new["goal"] if use_goal else None
        )
        hist = train_bc(
            net, data, cfg.rounds.epochs, cfg.bc.lr, cfg.batch_size, None, mirror=cfg.bc.mirror, jitter=cfg.bc.jitter,
            loss=cfg.bc.loss, goal_coef=cfg.bc.goal_coef, weight_decay=cfg.bc.weight_decay,
        )  # fmt: skip
        if swa is not None:
            swa.add(net, r)
        row = {"round": r, "states": len(data) - len(demos), "expert_gap": round(gap, 4), "mse": hist[-1]["mse"]}
        if per_round:
            val = float(per_round(net))
            row["val"] = round(val, 2)
            if val > best[0]:
                best = (val, copy.deepcopy(net.state_dict()), r)
        rows.append(row)
        if swa is not None and snapshots is not None and cfg.rounds.snapshots:
            recent.append(copy.deepcopy(net.state_dict()))
        if snapshots is not None and r in cfg.rounds.snapshots:
            if swa is not None:
                snapshots[r] = mean_state(list(recent))
            else:
                snapshots[r] = copy.deepcopy(best[1] if best else net.state_dict())
        if log:
            log(
                f"[closed-loop {r}/{rounds}] {row['states']} expert-labelled states, policy–expert gap "
                f"{gap:.3f}, mse {row['mse']:.4f}" + (f", validation SR {row['val']:.2f}%" if per_round else "")
            )
    if swa is not None and swa.mean is not None:
        net.load_state_dict(swa.state())
        score = float(validate(net)) if validate else None
        if score is not None:
            rows.append({"round": "mean", "states": len(data) - len(demos), "val": round(score, 2)})
        if log:
            scored = f" (validation SR {score:.2f}%)" if score is not None else ""
            log(f"[closed-loop] keeping the mean of rounds {swa.first}–{rounds}{scored}")
    elif best:
        net.load_state_dict(best[1])
        if log:
            log(f"[closed-loop] keeping round {best[2]} (validation SR {best[0]:.2f}%)")
    net.eval()
    return rows
