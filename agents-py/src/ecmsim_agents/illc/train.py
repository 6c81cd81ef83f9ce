"""Training runs: the BC prior, then the adversarial phase (PPO against AIRL or GAIL) or DAgger, with CSV
logs, atomic checkpoints after every phase and iteration, and resumption of interrupted runs.

A run folder holds ``config.json``, ``bc_log.csv``, ``log.csv``, ``checkpoint.pt`` (everything
needed to resume) and, when finished, ``policy.pt`` (the network and its config).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import Collector

from ..client import Client
from ..demos import DemoDataset
from ..pool import GroupPool, patiently
from ..torchrl_env import ECMSimTorchEnv
from .adversarial import (
    AIRL,
    GAIL,
    PriorFeatureAIRL,
    RunningStd,
    expert_transitions,
    rollout_transitions,
    shaped_rewards,
    update_discriminator,
)
from .bc import AVERAGES, bc_loss, train_bc
from .dagger import (
    LabelledStates,
    check_settings,
    dart_rollouts,
    dart_state_count,
    expert_labelled,
    train_dagger,
)
from .evaluate import evaluate, net_policy
from .nets import ActorCritic, freeze
from .ppo import collector_policy, ppo_update, set_advantages
from .presets import Config
from .progress import bar, log_line
from .scalars import Scalars


def save_atomic(obj, path: Path) -> None:
    """``torch.save`` to a temporary file, then rename: a crash never leaves half a checkpoint."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def make_net(cfg: Config) -> ActorCritic:
    """The actor-critic of a config."""
    return ActorCritic(
        cfg.use_depth,
        list(cfg.channels),
        cfg.hidden,
        size=(cfg.height, cfg.width),
        pool=cfg.pool,
        coord_conv=cfg.coord_conv,
        strides=list(cfg.strides) or None,
        goal_head=cfg.bc_goal_coef > 0,
        use_rgb=cfg.use_rgb,
        fovea=cfg.fovea,
        mirror_average=cfg.mirror_average == "all",
    )


def load_policy(run: Path, file: str = "policy.pt") -> tuple[ActorCritic, Config]:
    """The trained network of a finished run (``prior.pt``: its BC prior)."""
    blob = torch.load(run / file, weights_only=False)
    cfg = Config(**blob["config"])
    net = make_net(cfg)
    net.load_state_dict(blob["net"])
    net.eval()
    net.mirror_average = cfg.mirror_average != "none"  # a finished run's policy, as deployed
    return net, cfg


# What a prior must share with the run that starts from it: the network's shape, and the
# held-out scenes (the validation guard needs scenes the prior never trained on).
PRIOR_NET_FIELDS = ("width", "height", "use_depth", "use_rgb", "fovea", "channels", "hidden", "pool", "coord_conv",
                    "strides")  # fmt: skip
PRIOR_SPLIT_FIELDS = ("seed", "val_seed", "val_scenes")


def load_prior(cfg: Config) -> dict:
    """The ``{"config", "net"}`` of ``cfg.prior``, checked against ``cfg`` (``PRIOR_NET_FIELDS``,
    the goal head, and with validation scenes ``PRIOR_SPLIT_FIELDS``); a ValueError names what
    differs."""
    path = Path(cfg.prior)
    if cfg.algo == "bc":
        raise ValueError(f"prior={cfg.prior!r} with algo=bc: a BC run trains its prior; there is nothing left to train")
    if not path.is_file():
        raise ValueError(f"prior {path}: no such file (a run's prior.pt)")
    try:
        blob = torch.load(path, weights_only=False)
        theirs = Config(**blob["config"])
        state = blob["net"]
    except Exception as e:
        raise ValueError(f"prior {path}: not a saved prior ({type(e).__name__}: {e})") from e
    names = list(PRIOR_NET_FIELDS) + (list(PRIOR_SPLIT_FIELDS) if cfg.val_scenes > 0 else [])
    differ = [
        f"{f}={getattr(theirs, f)!r} (this run: {getattr(cfg, f)!r})"
        for f in names
        if getattr(theirs, f) != getattr(cfg, f)
    ]
    if (theirs.bc_goal_coef > 0) != (cfg.bc_goal_coef > 0):
        differ.append(
            f"goal head {'with' if theirs.bc_goal_coef > 0 else 'without'} (bc_goal_coef={theirs.bc_goal_coef})"
        )
    if differ:
        raise ValueError(f"prior {path} does not fit this run: its " + ", ".join(differ))
    return {"config": theirs.to_dict(), "net": state}


def write_rows(path: Path, rows: list[dict], *empty: str) -> None:
    """``rows`` as a CSV file (the header ``empty`` when there are none)."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else list(empty))
        w.writeheader()
        w.writerows(rows)


def validation_split(train_scenes: list[str], cfg: Config) -> tuple[list[str], list[str]]:
    """``(fit, validation)``: ``cfg.val_scenes`` training scenes drawn by ``cfg.seed`` (or
    ``cfg.val_seed``) are held out (never trained on, by BC or the adversarial phase), the rest is
    trained on."""
    if cfg.val_scenes <= 0:
        return list(train_scenes), []
    if cfg.val_scenes >= len(train_scenes):
        raise ValueError(f"val_scenes={cfg.val_scenes} leaves none of the {len(train_scenes)} training scenes")
    order = np.random.default_rng(cfg.held_out_seed).permutation(len(train_scenes))
    held = set(order[: cfg.val_scenes].tolist())
    return (
        [s for i, s in enumerate(train_scenes) if i not in held],
        [s for i, s in enumerate(train_scenes) if i in held],
    )


def validation_sr(client: Client, net: ActorCritic, cfg: Config, scenes: list[str]) -> float:
    """SR (%) of the deterministic policy on the held-out training scenes, from their canonical
    evaluation starts (the same starts every time, so values are comparable across a run)."""
    net.eval()
    r = evaluate(
        client, net_policy(net), episodes=cfg.val_episodes, num_envs=cfg.eval_envs, width=cfg.width,
        height=cfg.height, depth=cfg.use_depth, scenes=scenes, show=False,
    )  # fmt: skip
    return float(r["summary"]["success_rate"]["mean"])


def load_demos(client: Client, cfg: Config) -> DemoDataset:
    """The training split's expert + SPTA demonstrations (``cfg.demo_spta_rate`` SPTA paths per
    scene), rendered by the server."""
    return DemoDataset.from_server(
        client,
        split="train",
        rate=cfg.demo_spta_rate,
        seed=cfg.seed,
        width=cfg.width,
        height=cfg.height,
        depth=cfg.use_depth,
    )


def with_dart(client: Client, cfg: Config, demos: DemoDataset, scenes: list[str], log) -> DemoDataset:
    """BC's data: ``demos`` plus ``cfg.demo_dart_rollouts`` rollouts of the noisy expert on
    ``scenes`` (DART; ``dagger.dart_rollouts``), goal-labelled when ``demos`` is."""
    if cfg.demo_dart_rollouts == 0:
        return demos
    t0, gap, entries = time.monotonic(), [0.0], [0]

    def measured(rollouts):
        for r in rollouts:
            gap[0] += float(np.abs(r["policy_action"] - r["action"]).sum())
            entries[0] += r["action"].size
            yield r

    count = dart_state_count(cfg)
    rollouts = dart_rollouts(client, cfg, scenes, demos.goal_pose if demos.goal is not None else None)
    out = demos.with_state_blocks(measured(rollouts), count)
    log(
        f"DART: {count} states of the expert acting with noise {cfg.bc_dart_noise} "
        f"(mean |acted − expert| {gap[0] / max(entries[0], 1):.3f}; {time.monotonic() - t0:.1f} s)"
    )
    return out


def train(
    cfg: Config,
    client: Client,
    out: Path,
    log=log_line,
    pool: str | None = None,
    grace: float = 0.0,
    logger: str = "csv",
) -> Path:
    """Trains ``cfg.algo`` into the run folder ``out`` (resuming what is already there).

    ``pool``: an endpoint (a router, or a server) whose live servers all host the training
    scenes; the adversarial phase's rollouts are then spread over them
    (:class:`~ecmsim_agents.pool.GroupPool`), with the same episodes as on ``client``'s server
    alone. Demonstrations and validation stay on ``client``. ``grace``: seconds the run waits
    for a server that went away (its envs' new home, or ``client``'s server for a validation)
    before it fails; it then goes on from the same iteration. ``logger``: ``csv`` (the CSV logs)
    or ``tensorboard`` (also their scalars as event files in ``out/tensorboard``; illc/scalars.py).
    """
    scalars = Scalars(logger, out)
    try:
        return _train(cfg, client, out, log, pool, grace, scalars)
    finally:
        scalars.close()


def check_rounds(cfg: Config) -> None:
    """Refuses DAgger, DART and snapshot settings that would fail, or do nothing, only after BC (or
    the DART rollouts) has run."""
    check_settings(cfg, cfg.dagger_rounds if cfg.algo == "dagger" else cfg.closed_loop_rounds)
    if cfg.bc_dart_rollouts < 0 or not (math.isfinite(cfg.bc_dart_noise) and cfg.bc_dart_noise >= 0):
        raise ValueError(
            f"bc_dart_rollouts={cfg.bc_dart_rollouts}, bc_dart_noise={cfg.bc_dart_noise}: need ≥ 0 and a finite ≥ 0"
        )
    if cfg.closed_loop_offline_spta < -1:
        raise ValueError(f"closed_loop_offline_spta={cfg.closed_loop_offline_spta}: need ≥ 0, or −1 for spta_rate")
    bad = [n for n in cfg.phase_snapshots if not (0 < n < cfg.iterations and n % cfg.val_every == 0)]
    if bad or (cfg.phase_snapshots and cfg.val_scenes == 0):
        raise ValueError(
            f"phase_snapshots={cfg.phase_snapshots}: each must be a multiple of val_every={cfg.val_every} "
            f"below iterations={cfg.iterations}, with validation scenes (val_scenes={cfg.val_scenes})"
        )


# The string options and the values each may take, checked before anything trains.
CHOICES = {
    "bc_select": ("validation", "last"),
    "bc_average": AVERAGES,
    "phase_keep": ("validation", "last"),
    "disc_expert": ("demos", "paths"),
    "disc_input": ("pixels", "prior"),
    "mirror_average": ("none", "eval", "all"),
}


def check_choice(cfg: Config, name: str) -> None:
    """A ValueError naming the option, its value and what it may be, unless ``CHOICES`` allows it."""
    value, allowed = getattr(cfg, name), CHOICES[name]
    if value not in allowed:
        raise ValueError(f"{name}={value!r}: expected one of {', '.join(map(repr, allowed))}")


def _train(cfg: Config, client: Client, out: Path, log, pool: str | None, grace: float, scalars: Scalars) -> Path:
    """:func:`train` with its scalar logger open."""
    for name in CHOICES:
        check_choice(cfg, name)
    check_rounds(cfg)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    torch.manual_seed(cfg.torch_seed)
    net = make_net(cfg)
    ckpt_path = out / "checkpoint.pt"
    ckpt = torch.load(ckpt_path, weights_only=False) if ckpt_path.exists() else None
    if ckpt:
        net.load_state_dict(ckpt["net"])
        log(f"resuming {out} at phase {ckpt['phase']}, iteration {ckpt.get('iteration', 0)}")
    phase = ckpt["phase"] if ckpt else "bc"
    # Checked before the demonstrations are rendered, so that a wrong prior fails at once.
    prior = load_prior(cfg) if cfg.prior and phase == "bc" else None
    t0 = time.monotonic()
    demos = load_demos(client, cfg)
    fit, val = validation_split(demos.scenes, cfg)
    if val:
        demos = demos.subset(fit)
        log(f"validation: {len(val)} training scenes held out ({', '.join(val)})")
    log(f"{len(demos)} demonstration transitions from {len(demos.scenes)} scenes ({time.monotonic() - t0:.1f} s)")
    validate = None
    if val:
        validate = lambda n: patiently(  # noqa: E731
            lambda: validation_sr(client, n, cfg, val), grace, log, "validation"
        )
    if phase == "bc":
        if prior is not None:
            net.load_state_dict(prior["net"])
            save_atomic(prior, out / "prior.pt")
            log(f"prior: {cfg.prior} (BC not trained here)")
        elif cfg.algo in ("illc", "bc", "dagger"):
            last: dict = {}
            averages: dict = {}
            hist = train_bc(
                net,
                with_dart(client, cfg, demos, fit, log),
                cfg.bc_epochs,
                cfg.bc_lr,
                cfg.batch_size,
                log,
                mirror=cfg.bc_mirror,
                jitter=cfg.bc_jitter,
                validate=validate if cfg.bc_select == "validation" else None,
                loss=cfg.bc_loss,
                goal_coef=cfg.bc_goal_coef,
                weight_decay=cfg.bc_weight_decay,
                roll_deg=cfg.bc_roll_deg,
                last_state=last,
                average=cfg.bc_average,
                ema_decay=cfg.bc_ema_decay,
                swa_epochs=cfg.bc_swa_epochs,
                averages=averages,
            )
            write_rows(out / "bc_log.csv", hist, "epoch", "nll")
            for row in hist:
                scalars.row("bc", row, int(row.get("epoch", 0)))
            # The prior alone is a BC run on the same data: the BC baseline, unless the closed-loop
            # rounds replaced its offline SPTA paths (`closed_loop_offline_spta`).
            as_bc = replace(
                cfg, algo="bc", spta_rate=cfg.demo_spta_rate, bc_dart_rollouts=cfg.demo_dart_rollouts
            ).to_dict()
            save_atomic({"config": as_bc, "net": net.state_dict()}, out / "prior.pt")
            if cfg.bc_select == "validation" and validate is not None:
                # The last epoch beside the validated one: `bc_select=last` without a second run.
                save_atomic({"config": as_bc, "net": last}, out / "prior_last.pt")
            # The weight averages beside the kept weights: `bc_average` judged without a second run.
            for which, state in averages.items():
                save_atomic({"config": as_bc, "net": state}, out / f"prior_{which}.pt")
        phase = {"bc": "done", "dagger": "dagger"}.get(cfg.algo, "adversarial")
        if phase == "adversarial" and cfg.refines_prior:
            phase = "closed_loop"
        save_atomic({"phase": phase, "net": net.state_dict(), "iteration": 0}, ckpt_path)
    prior_val = None
    if phase in ("closed_loop", "dagger"):
        # DAgger alone (algo dagger) or ILLC's closed-loop rounds before its adversarial phase. Not
        # resumable mid-phase: an interrupted one starts again from the prior.
        alone = phase == "dagger"
        last: dict = {}
        snapshots: dict[int, dict] = {}
        best: dict = {}
        kept: dict = {}
        rounds = None if alone else cfg.closed_loop_rounds
        rows = train_dagger(
            cfg, net, demos, client, fit, validate, log, rounds, last_state=last, snapshots=snapshots, best_state=best,
            kept=kept,
        )  # fmt: skip
        write_rows(out / f"{phase}_log.csv", rows, "round")
        for r, state in snapshots.items():
            file = f"policy_round{r}.pt" if alone else f"closed_loop_round{r}.pt"
            save_atomic({"config": replace(cfg, algo="dagger").to_dict(), "net": state}, out / file)
        if validate is not None:
            # The last round beside the validated one (`policy_last.pt` for DAgger alone).
            name = "policy_last.pt" if alone else "closed_loop_last.pt"
            save_atomic({"config": replace(cfg, algo="dagger").to_dict(), "net": last}, out / name)
        if best:
            # The best validated round beside the kept average: `dagger_swa_rounds = 0` judged
            # without a second run.
            name = "policy_best.pt" if alone else "closed_loop_best.pt"
            save_atomic({"config": replace(cfg, algo="dagger", dagger_swa_rounds=0).to_dict(), "net": best}, out / name)
        for row in rows:
            scalars.row(phase, row, int(row.get("round", 0)))
        if not alone:
            refined = {"config": replace(cfg, algo="dagger").to_dict(), "net": net.state_dict()}
            save_atomic(refined, out / "closed_loop.pt")
        phase = "done" if alone else "adversarial"
        save_atomic({"phase": phase, "net": net.state_dict(), "iteration": 0}, ckpt_path)
        prior_val = kept.get("val")
    if phase == "adversarial":
        adversarial(
            cfg,
            net,
            demos,
            client,
            out,
            ckpt if ckpt and ckpt["phase"] == "adversarial" else None,
            log,
            fit if val else None,
            validate,
            pool,
            grace,
            scalars,
            prior_val,
        )
    save_atomic({"config": cfg.to_dict(), "net": net.state_dict()}, out / "policy.pt")
    return out / "policy.pt"


def make_discriminator(cfg: Config, net: ActorCritic):
    """The adversarial phase's discriminator of ``cfg``: AIRL (illc, ppo) on pixels or on the
    prior's features (``disc_input``), or GAIL."""
    size = (cfg.height, cfg.width)
    check_choice(cfg, "disc_input")
    if cfg.algo not in ("illc", "ppo"):
        return GAIL(cfg.use_depth, size, cfg.pool)
    if cfg.disc_input == "prior":
        # Frozen at the phase's start: the copy is the prior, whatever PPO does to the policy.
        return PriorFeatureAIRL(net, cfg.gamma, logpi_weight=cfg.airl_logpi_weight)
    return AIRL(cfg.use_depth, cfg.gamma, size, cfg.pool, cfg.airl_logpi_weight)


def adversarial(
    cfg: Config,
    net: ActorCritic,
    demos: DemoDataset,
    client: Client,
    out: Path,
    ckpt,
    log,
    scenes: list[str] | None = None,
    validate=None,
    pool: str | None = None,
    grace: float = 0.0,
    scalars: Scalars | None = None,
    prior_val: float | None = None,
) -> None:
    """PPO against the AIRL (illc, ppo) or GAIL discriminator, rollouts from the training scenes
    (``scenes``: those not held out).

    With ``validate(net)`` (SR on held-out training scenes), the policy is validated before the
    first update and every ``cfg.val_every`` iterations, and the best one (the prior unless an
    iterate beats it) is what the run keeps: the phase cannot end below its prior there.
    ``prior_val``: the starting weights' validation SR when the closed-loop rounds just measured
    it (validation is deterministic, so it is not measured twice).
    """
    disc = make_discriminator(cfg, net)
    # Frozen parts keep the prior's features, which transfer to unseen scenes (docs/results.md).
    opt_pi = torch.optim.Adam(freeze(net, cfg.ppo_freeze), lr=cfg.ppo_lr)
    opt_d = torch.optim.Adam(disc.parameters(), lr=cfg.disc_lr)
    start = 0
    # A checkpoint written between BC and the first iteration holds the prior only.
    if ckpt and "disc" in ckpt:
        disc.load_state_dict(ckpt["disc"])
        opt_pi.load_state_dict(ckpt["opt_pi"])
        opt_d.load_state_dict(ckpt["opt_d"])
        start = ckpt["iteration"]
    n, t = cfg.num_envs, cfg.rollout_steps
    group = None
    if pool:
        group = GroupPool(
            pool, n, split=None if scenes else "train", scenes=scenes, width=cfg.width, height=cfg.height,
            depth="float32" if cfg.use_depth else "none", seed=cfg.seed + start, autoreset="disabled",
            grace=grace, log=log,
        )  # fmt: skip
        log(f"[{cfg.algo}] rollouts over {len(group.groups)} servers: {group.sizes} envs")
    env = ECMSimTorchEnv(
        n, client=client, split=None if scenes else "train", scenes=scenes, width=cfg.width, height=cfg.height,
        depth=cfg.use_depth, seed=cfg.seed + start, group=group,
    )  # fmt: skip
    best_path = out / "best.pt"
    best_val = ckpt.get("best_val") if ckpt else None
    if validate is not None and best_val is None:
        best_val = validate(net) if prior_val is None else prior_val
        save_atomic({"net": net.state_dict(), "iteration": start}, best_path)
        log(f"[{cfg.algo}] validation SR before the adversarial phase {best_val:.2f}%")
    policy = collector_policy(net)
    labelled = None
    if cfg.bc_rollout_labels:
        if cfg.bc_coef <= 0:
            raise ValueError("bc_rollout_labels needs a BC term: set bc_coef > 0")
        policy = expert_labelled(policy, env)
        labelled = LabelledStates(cfg.bc_rollout_capacity, cfg.batch_size, cfg.use_depth, cfg.seed + 1)
    collector = Collector(env, policy, frames_per_batch=n * t, total_frames=-1, auto_register_policy_transforms=False)
    expert_rb = demos.replay_buffer(batch_size=cfg.batch_size, seed=cfg.seed)
    # The BC term keeps every demonstration; the discriminator may see the expert's paths alone.
    disc_rb = expert_rb
    if cfg.disc_expert == "paths":
        disc_rb = demos.expert_paths().replay_buffer(batch_size=cfg.batch_size, seed=cfg.seed + 2)
    reward_scale = RunningStd()
    if ckpt and "reward_scale" in ckpt:
        reward_scale.__dict__.update(ckpt["reward_scale"])
    log_path = out / "log.csv"
    fields = [
        "iteration", "frames", "minutes", "disc_loss", "d_expert", "d_policy", "adv_reward", "task_reward",
        "episodes", "rollout_sr", "value_loss", "approx_kl", "clip_frac", "bc_mse", "ppo_epochs_run",
        "grad_penalty", "val_sr", "bc_rollout_mse", "labelled_states",
    ]  # fmt: skip
    new_log = not log_path.exists() or start == 0
    logf = open(log_path, "w" if new_log else "a", newline="")
    writer = csv.DictWriter(logf, fieldnames=fields)
    if new_log:
        writer.writeheader()
    t0 = time.monotonic()
    d = cfg.use_depth
    progress = bar(cfg.iterations, cfg.algo, "iter", initial=min(start, cfg.iterations))

    def bc_term() -> tuple[torch.Tensor, dict]:
        e = expert_rb.sample()
        bc, mse, *_ = bc_loss(net, e["rgb"], e["depth"] if d else None, e["action"], cfg.bc_loss, False)
        stats = {"bc_mse": mse.item()}
        if labelled is not None and len(labelled):
            # Half the weight on the states the policy reached, labelled by the expert.
            s = labelled.sample()
            bc_s, mse_s, *_ = bc_loss(net, s["rgb"], s["depth"] if d else None, s["action"], cfg.bc_loss, False)
            bc = (bc + bc_s) / 2
            stats["bc_rollout_mse"] = mse_s.item()
        return cfg.bc_coef * bc, stats

    lost_seen = moves_seen = 0
    t_iter = time.monotonic()
    done_iterations = start
    try:
        for it, td in enumerate(collector, start=start):
            if it >= cfg.iterations or (cfg.max_minutes and time.monotonic() - t0 > 60 * cfg.max_minutes):
                break
            # A pool's server that went away: its episodes ended as truncated, its envs moved.
            lost, moves = getattr(group, "lost_servers", []), getattr(group, "moves", [])
            if len(lost) > lost_seen:
                log(f"[{cfg.algo}] iteration {it}: lost server(s) {', '.join(lost[lost_seen:])}; their envs moved")
                lost_seen = len(lost)
            if len(moves) > moves_seen:
                back = "; ".join(moves[moves_seen:])
                log(f"[{cfg.algo}] iteration {it}: envs back on a server that joined again: {back}")
                moves_seen = len(moves)
            flat = td.reshape(-1)
            if labelled is not None:
                labelled.add(flat)
            # Discriminator: expert transitions (label 1) against this rollout (label 0).
            disc_stats = update_discriminator(
                disc,
                opt_d,
                lambda: expert_transitions(disc_rb.sample(), net, d),
                lambda flat=flat: rollout_transitions(flat[torch.randint(len(flat), (cfg.batch_size,))], d),
                cfg.disc_steps,
                cfg.disc_gp,
            )
            d_e, d_p = disc_stats["d_expert"], disc_stats["d_policy"]
            # The rollout's rewards under the updated discriminator, then its advantages.
            reward = shaped_rewards(
                disc, flat, d, reward_scale, cfg.reward_norm, cfg.reward_clip, env.group.episode["max_steps"]
            )
            set_advantages(net, flat, reward, (n, t), cfg.gamma, cfg.lmbda, d)
            ppo_stats = ppo_update(
                net, opt_pi, flat, cfg, d, value_only=it < cfg.value_warmup,
                extra_loss=bc_term if cfg.bc_coef > 0 else None,
            )  # fmt: skip
            done = flat["next", "done"].reshape(-1)
            wins = (flat["next", "success"].reshape(-1) & flat["next", "terminated"].reshape(-1)).sum()
            row = {
                "iteration": it + 1,
                "frames": (it + 1) * n * t,
                "minutes": round((time.monotonic() - t0) / 60, 3),
                "disc_loss": round(disc_stats["disc_loss"], 4),
                "grad_penalty": round(disc_stats["grad_penalty"], 4),
                "d_expert": round(d_e, 3),
                "d_policy": round(d_p, 3),
                "adv_reward": round(float(reward.mean()), 4),
                "task_reward": round(float(flat["next", "reward"].mean()), 4),
                "episodes": int(done.sum()),
                "rollout_sr": round(100 * float(wins) / max(int(done.sum()), 1), 2),
                **{k: round(v, 5) for k, v in ppo_stats.items()},
            }
            if labelled is not None:
                row["labelled_states"] = len(labelled)
            if validate is not None and ((it + 1) % cfg.val_every == 0 or it + 1 == cfg.iterations):
                row["val_sr"] = round(validate(net), 2)
                if row["val_sr"] > best_val:
                    best_val = row["val_sr"]
                    save_atomic({"net": net.state_dict(), "iteration": it + 1}, best_path)
                if it + 1 in cfg.phase_snapshots:
                    kept = torch.load(best_path, weights_only=False)
                    snapshot = {"config": cfg.to_dict(), "net": kept["net"], "iteration": kept["iteration"]}
                    save_atomic(snapshot, out / f"policy_iter{it + 1}.pt")
                net.train()
            writer.writerow(row)
            logf.flush()
            if scalars is not None:
                now = time.monotonic()
                scalars.row("adversarial", {**row, "iteration_s": now - t_iter}, it + 1)
                t_iter = now
            progress.set_postfix({"D(e)": f"{d_e:.2f}", "D(p)": f"{d_p:.2f}", "SR": f"{row['rollout_sr']:.0f}%"})
            progress.update()
            log(
                f"[{cfg.algo} {it + 1}/{cfg.iterations}] frames {row['frames']} D(expert) {d_e:.2f} "
                f"D(policy) {d_p:.2f} rollout SR {row['rollout_sr']:.1f}% ({row['episodes']} episodes) "
                f"{row['minutes']:.1f} min"
            )
            save_atomic(
                {
                    "phase": "adversarial",
                    "iteration": it + 1,
                    "net": net.state_dict(),
                    "disc": disc.state_dict(),
                    "opt_pi": opt_pi.state_dict(),
                    "opt_d": opt_d.state_dict(),
                    "reward_scale": dict(reward_scale.__dict__),
                    "best_val": best_val,
                },
                out / "checkpoint.pt",
            )
            done_iterations = it + 1
    finally:
        progress.close()
        logf.close()
        collector.shutdown()
        env.close()
    if validate is not None and best_path.exists():
        # The last iterate beside the validated one: `phase_keep=last` judged without a second run.
        last = {"config": cfg.to_dict(), "net": net.state_dict(), "iteration": done_iterations}
        save_atomic(last, out / "policy_last.pt")
        best = torch.load(best_path, weights_only=False)
        if cfg.phase_keep == "last":
            log(
                f"[{cfg.algo}] keeping the last iterate, iteration {done_iterations} (the best validated: "
                f"iteration {best['iteration']}, {best_val:.2f}%)"
            )
        else:
            net.load_state_dict(best["net"])
            log(f"[{cfg.algo}] keeping iteration {best['iteration']} (validation SR {best_val:.2f}%)")
