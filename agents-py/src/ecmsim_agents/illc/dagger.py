"""DAgger (Ross, Gordon & Bagnell 2011) with the served expert, which is closed-loop SPTA.

The server's expert (``episode::expert_action``) plans the SPTA path from the current pose to the
demonstration's waypoints and takes its first step: the same rule that makes SPTA's augmented
demonstrations from random starts, applied at the states the policy visits instead. Its labels
are a function of the recorded trajectory and the simulator's pose, nothing a recording lacks
(docs/decisions.md, "Closed-loop SPTA"). ``--algo dagger`` runs it alone;
``closed_loop_rounds`` runs it between ILLC's prior and its adversarial phase.

Each round rolls out the current deterministic policy on the training scenes (β = 0: the prior
already stands for DAgger's expert-only first round), labels every visited state with the
server's expert action (``expert``) and, when the net has a goal head, with the goal relative to
the camera (``demos.goal_action``), adds them to the data and refits on all of it. With a
validation function the best round is kept (the prior counts as round 0); with
``dagger_swa_rounds`` the mean of the last rounds' weights is kept instead.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from ..client import Client
from ..demos import DemoDataset, goal_action, uniform_buffer
from .bc import SCHEDULES, WeightAverages, train_bc
from .evaluate import net_policy
from .nets import ActorCritic
from .presets import Config


def collect_size(cfg: Config) -> int:
    """How many states one :func:`collect` returns: ``cfg.num_envs × cfg.rollout_steps``."""
    return cfg.num_envs * cfg.rollout_steps


def collect(
    client: Client,
    net: ActorCritic | None,
    cfg: Config,
    scenes: list[str],
    seed: int,
    goal_pose: dict | None,
    noise: float = 0.0,
) -> dict:
    """:func:`collect_size` states visited by the deterministic policy (episodes
    restart as they end), each with the expert's action there: ``rgb``, ``depth`` (or None),
    ``action``, ``policy_action`` (what the policy did there), ``scene`` (names) and, with
    ``goal_pose``, ``goal``. With ``net`` None the expert itself acts, its action plus Gaussian
    noise of standard deviation ``noise`` (seeded by ``seed``), clipped to ±1: DART's states."""
    policy = net_policy(net) if net is not None else None
    rng = np.random.default_rng(seed)
    rgb, depth, action, acted, names, goal = [], [], [], [], [], []
    with client.env_group(
        cfg.num_envs, split=None, scenes=scenes, width=cfg.width, height=cfg.height, depth=cfg.use_depth,
        max_steps=None, autoreset="next_step", seed=seed,
    ) as group:  # fmt: skip
        result = group.reset()
        for _ in range(cfg.rollout_steps):
            # Envs that ended on the last step restart on this one and ignore its action; their
            # frame is still a state the policy reached, and the expert labels it.
            expert = group.expert()
            rgb.append(np.array(result.rgb))
            if cfg.use_depth:
                depth.append(np.array(result.depth))
            action.append(expert)
            here = [group.scenes[int(k)] for k in result.info["scene"]]
            names.extend(here)
            if goal_pose is not None:
                poses = np.asarray(result.info["pose"], dtype=np.float64)
                goal.append(
                    np.stack([goal_action(np.stack([p, goal_pose[s]]))[0] for p, s in zip(poses, here, strict=True)])
                )
            if policy is None:
                acted.append(np.clip(expert + rng.normal(0.0, noise, expert.shape), -1.0, 1.0).astype(np.float32))
            else:
                acted.append(policy(result, group))
            result = group.step(acted[-1])
    return {
        "rgb": np.concatenate(rgb),
        "depth": np.concatenate(depth) if cfg.use_depth else None,
        "action": np.concatenate(action).astype(np.float32),
        "policy_action": np.concatenate(acted),
        "scene": names,
        "goal": np.concatenate(goal) if goal_pose is not None else None,
    }


def dart_rollouts(client: Client, cfg: Config, scenes: list[str], goal_pose: dict | None) -> Iterator[dict]:
    """``cfg.demo_dart_rollouts`` rollouts of the noisy expert (:func:`collect` without a net, noise
    ``cfg.bc_dart_noise``) on ``scenes``, one at a time as they are run (for
    ``DemoDataset.with_state_blocks``, which stores them without concatenating them): DART's data
    for BC. Their seeds are apart from the rounds' (``seed · 1000 + round``), so no rollout
    repeats a round's starts. They hold :func:`dart_state_count` states in all."""
    for k in range(cfg.demo_dart_rollouts):
        yield collect(client, None, cfg, scenes, 10**6 + cfg.seed * 1000 + k, goal_pose, cfg.bc_dart_noise)


def dart_state_count(cfg: Config) -> int:
    """How many states :func:`dart_rollouts` yields in all."""
    return cfg.demo_dart_rollouts * collect_size(cfg)


def check_settings(cfg: Config, rounds: int) -> None:
    """Refuses DAgger settings that cannot run: negative ``rounds``, ``dagger_epochs`` < 1, a
    negative ``dagger_refit_samples``, an unknown ``dagger_lr_schedule``, a negative
    ``dagger_swa_rounds``, or ``dagger_snapshots`` outside 1..``rounds``. ``illc train``
    calls it before BC, so that a bad value fails in seconds, not after the prior is trained."""
    if rounds < 0 or cfg.dagger_epochs < 1 or cfg.dagger_refit_samples < 0:
        raise ValueError(
            f"{rounds} DAgger rounds, dagger_epochs={cfg.dagger_epochs}, dagger_refit_samples="
            f"{cfg.dagger_refit_samples}: need ≥ 0, ≥ 1 and ≥ 0 (0 = all the data)"
        )
    if cfg.dagger_swa_rounds < 0:
        raise ValueError(f"dagger_swa_rounds={cfg.dagger_swa_rounds}: need ≥ 0 (0 = keep the best validated round)")
    if cfg.dagger_lr_schedule not in SCHEDULES:
        raise ValueError(f"dagger_lr_schedule={cfg.dagger_lr_schedule!r}: need one of {', '.join(SCHEDULES)}")
    outside = [r for r in cfg.dagger_snapshots if not 1 <= r <= rounds]
    if outside:
        raise ValueError(
            f"dagger_snapshots={cfg.dagger_snapshots}: rounds {outside} are not among this run's 1..{rounds}"
        )


def train_dagger(
    cfg: Config,
    net: ActorCritic,
    demos: DemoDataset,
    client: Client,
    scenes: list[str],
    validate: Callable[[ActorCritic], float] | None = None,
    log=None,
    rounds: int | None = None,
    last_state: dict | None = None,
    snapshots: dict[int, dict] | None = None,
    best_state: dict | None = None,
    kept: dict | None = None,
) -> list[dict]:
    """``rounds`` (default ``cfg.dagger_rounds``) rounds of collect, aggregate and refit (``cfg.dagger_epochs`` epochs
    over all the data, the BC settings of ``cfg``). Returns one row per round: ``round``,
    ``states`` (added in all), ``expert_gap`` (mean |policy − expert| action difference in the
    round's new states, before refitting), ``mse`` (of the refit) and ``val`` when validating.
    ``last_state``, when given, receives the last round's weights (those the validation may not
    keep), so that keeping the last round is judged without a second run. ``snapshots``, when given,
    maps rounds to the weights that would be kept had the run stopped there (filled in for the
    keys ``cfg.dagger_snapshots`` names); ``cfg.dagger_refit_samples`` > 0 bounds each refit. With
    ``cfg.dagger_swa_rounds`` > 0 the net ends as the mean of the last rounds' weights (all of
    them when there are fewer), and ``best_state``, when given, receives the best validated round
    (the prior counting as round 0; the last round without validation). ``kept``, when given and
    validating, receives the kept weights' validation SR as ``val``, so that the adversarial phase
    that follows need not validate the same weights again."""
    rounds = cfg.dagger_rounds if rounds is None else rounds
    check_settings(cfg, rounds)
    use_goal = cfg.bc_goal_coef > 0
    if use_goal and demos.goal_pose is None:
        raise ValueError("DAgger with the goal head needs the scenes' goal poses (demonstrations from a server)")
    data = demos
    if not use_goal and demos.goal is not None:
        data = copy.copy(demos)  # without the goal labels no loss reads (the states are shared)
        data.goal = None
    rows: list[dict] = []
    best = (validate(net), copy.deepcopy(net.state_dict()), 0) if validate else None
    # The average is tracked beside the rounds; their rollouts always use the current weights.
    swa = WeightAverages(net, 0.0, rounds, cfg.dagger_swa_rounds) if cfg.dagger_swa_rounds > 0 else None
    if best and log:
        log(f"[dagger] validation SR of the prior {best[0]:.2f}%")
    for r in range(1, rounds + 1):
        new = collect(client, net, cfg, scenes, cfg.seed * 1000 + r, demos.goal_pose if use_goal else None)
        gap = float(np.abs(new["policy_action"] - new["action"]).mean())
        data = data.with_states(
            new["rgb"], new["depth"], new["action"], new["scene"], new["goal"] if use_goal else None
        )
        hist = train_bc(
            net, data, cfg.dagger_epochs, cfg.bc_lr, cfg.batch_size, None, mirror=cfg.bc_mirror, jitter=cfg.bc_jitter,
            loss=cfg.bc_loss, goal_coef=cfg.bc_goal_coef, weight_decay=cfg.bc_weight_decay,
            samples=cfg.dagger_refit_samples, schedule=cfg.dagger_lr_schedule,
        )  # fmt: skip
        if swa is not None:
            swa.epoch_end(net, r)
        row = {"round": r, "states": len(data) - len(demos), "expert_gap": round(gap, 4), "mse": hist[-1]["mse"]}
        if validate:
            val = float(validate(net))
            row["val"] = round(val, 2)
            if val > best[0]:
                best = (val, copy.deepcopy(net.state_dict()), r)
        rows.append(row)
        if snapshots is not None and r in cfg.dagger_snapshots:
            snapshots[r] = copy.deepcopy(best[1] if best else net.state_dict())
        if log:
            log(
                f"[dagger {r}/{rounds}] {row['states']} expert-labelled states, policy–expert gap "
                f"{gap:.3f}, mse {row['mse']:.4f}" + (f", validation SR {row['val']:.2f}%" if validate else "")
            )
    if last_state is not None:
        last_state.update(copy.deepcopy(net.state_dict()))
    if swa is not None and swa.swa is not None:
        if best_state is not None:
            best_state.update(copy.deepcopy(best[1] if best else net.state_dict()))
        net.load_state_dict(swa.state("swa"))
        score = float(validate(net)) if validate else None
        if kept is not None and score is not None:
            kept["val"] = score
        if log:
            scored = f" (validation SR {score:.2f}%)" if score is not None else ""
            rival = f"; the best validated round: {best[2]}, {best[0]:.2f}%" if best else ""
            log(f"[dagger] keeping the mean of rounds {swa.swa_from}–{rounds}{scored}{rival}")
    elif best:
        net.load_state_dict(best[1])
        if kept is not None:
            kept["val"] = best[0]
        if log:
            log(f"[dagger] keeping round {best[2]} (validation SR {best[0]:.2f}%)")
    net.eval()
    return rows


class _ExpertNow(nn.Module):
    """The served expert's actions at the env's current states (the input only orders the call)."""

    def __init__(self, env):
        super().__init__()
        self.env = env

    def forward(self, rgb):
        """``[N, 6]`` float32, for the states whose ``rgb`` the policy is about to act on."""
        return self.env.expert_actions().to(torch.float32).reshape(rgb.shape[0], -1)


def expert_labelled(policy: TensorDictModule, env) -> TensorDictSequential:
    """``policy`` with an ``expert_action`` entry written first: the served expert's action at the
    state being acted on (``env``: an ``ECMSimTorchEnv``). DAgger's label of every visited state,
    at one request per step."""
    return TensorDictSequential(TensorDictModule(_ExpertNow(env), in_keys=["rgb"], out_keys=["expert_action"]), policy)


class LabelledStates:
    """The states a rollout visited with their expert labels, for the BC term: a buffer of at
    most ``capacity`` states (first in, first out), sampled uniformly by a seeded generator."""

    def __init__(self, capacity: int, batch_size: int, use_depth: bool, seed: int):
        if capacity < 1:
            raise ValueError(f"bc_rollout_capacity={capacity}: need ≥ 1")
        self.use_depth = use_depth
        self.rb = uniform_buffer(capacity, batch_size, seed)

    def __len__(self) -> int:
        return len(self.rb)

    def add(self, flat: TensorDict) -> None:
        """Adds a flattened rollout's states (``rgb``, ``depth``, ``expert_action``)."""
        entries = {"rgb": flat["rgb"], "action": flat["expert_action"]}
        if self.use_depth:
            entries["depth"] = flat["depth"]
        self.rb.extend(TensorDict(entries, batch_size=[len(flat)]))

    def sample(self) -> TensorDict:
        """A minibatch: ``rgb``, ``action`` and, with depth, ``depth``."""
        return self.rb.sample()
