"""Training runs: the BC prior, then the adversarial phase (PPO against AIRL or GAIL) or the
closed-loop rounds, with CSV logs, atomic checkpoints after every phase and iteration, and
resumption of interrupted runs. Every choice inside a run (BC's epoch, the adversarial phase's
guard) reads the ``val`` split and nothing else.

A run folder holds ``config.json``, ``bc_log.csv``, ``log.csv``, ``checkpoint.pt`` (everything
needed to resume) and, when finished, ``policy.pt`` (the network and its config).
"""

from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import torch
from torchrl.collectors import Collector

from ..client import Client
from ..demos import DemoDataset
from ..pool import GroupPool, patiently
from ..torchrl_env import ECMSimTorchEnv
from .adversarial import (
    AIRL,
    GAIL,
    RunningStd,
    expert_transitions,
    rollout_transitions,
    shaped_rewards,
    update_discriminator,
)
from .bc import bc_loss, train_bc
from .dagger import check_settings, train_dagger
from .evaluate import evaluate, net_policy
from .nets import ActorCritic
from .ppo import collector_policy, ppo_update, set_advantages
from .presets import ALGOS, REMOVED_ALGOS, REMOVED_AT, Config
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
    )


def load_policy(run: Path, file: str = "policy.pt") -> tuple[ActorCritic, Config]:
    """The trained network of a finished run (``prior.pt``: its BC prior)."""
    blob = torch.load(run / file, weights_only=False)
    cfg = Config.from_dict(blob["config"], str(run / file))
    net = make_net(cfg)
    net.load_state_dict(blob["net"])
    net.eval()
    net.mirror_average = cfg.mirror_average != "none"  # a finished run's policy, as deployed
    return net, cfg


# What a prior must share with the run that starts from it: the network's shape.
PRIOR_NET_FIELDS = ("width", "height", "use_depth", "use_rgb", "channels", "hidden", "pool", "coord_conv",
                    "strides")  # fmt: skip


def load_prior(cfg: Config) -> dict:
    """The ``{"config", "net"}`` of ``cfg.prior``, checked against ``cfg`` (``PRIOR_NET_FIELDS``
    and the goal head); a ValueError names what differs."""
    path = Path(cfg.prior)
    if cfg.algo in ("bc", "gail"):
        raise ValueError(
            f"prior={cfg.prior!r} with algo={cfg.algo}: "
            + ("a BC run trains its prior" if cfg.algo == "bc" else "the paper's GAIL starts from random weights")
        )
    if not path.is_file():
        raise ValueError(f"prior {path}: no such file (a run's prior.pt)")
    try:
        blob = torch.load(path, weights_only=False)
        state = blob["net"]
        theirs = Config.from_dict(blob["config"], str(path))
    except ValueError:
        raise
    except Exception as e:
        raise ValueError(f"prior {path}: not a saved prior ({type(e).__name__}: {e})") from e
    names = list(PRIOR_NET_FIELDS)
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
    # Every key of every row, in the order they first appear (a last row may add one).
    names = list(dict.fromkeys(k for row in rows for k in row)) if rows else list(empty)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=names)
        w.writeheader()
        w.writerows(rows)


def validation_scenes(client: Client, cfg: Config) -> list[str]:
    """The scenes of ``cfg.val_split`` on the server (none when it is ``""``). A scene set without
    that split is refused where a choice needs it (the adversarial phase's guard, BC's
    ``bc_select = "validation"``), with how to get one; elsewhere nothing is validated."""
    if not cfg.val_split:
        return []
    if cfg.val_split in ("train", "test", "test-large"):
        raise ValueError(
            f"val_split={cfg.val_split!r}: choices read a split of their own, never a training or test split"
        )
    splits = client.info()["splits"]
    if splits.get(cfg.val_split):
        return list(splits[cfg.val_split])
    if cfg.algo in ("illc", "gail") or (cfg.bc_select == "validation" and cfg.algo != "gail"):
        raise ValueError(
            f"the server's scenes have no {cfg.val_split!r} split (splits: {', '.join(sorted(splits))}): generate them "
            "with `ecmsim scenes generate --val 20 …`, or train without validation (--set val_split='\"\"')"
        )
    return []


def validation_sr(client: Client, net: ActorCritic, cfg: Config, scenes: list[str]) -> float:
    """SR (%) of the deterministic policy on the validation scenes, from their canonical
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


def check_config(cfg: Config) -> None:
    """Refuses an unknown or removed ``algo``, string options outside ``CHOICES`` and closed-loop
    settings that would fail only after BC has run; each ValueError is one line that names what
    may be used instead."""
    if cfg.algo in REMOVED_ALGOS:
        raise ValueError(f"algo={cfg.algo!r} was removed: use {REMOVED_ALGOS[cfg.algo]}")
    if cfg.algo not in ALGOS:
        raise ValueError(f"algo={cfg.algo!r}: expected one of {', '.join(ALGOS)}")
    for name in CHOICES:
        check_choice(cfg, name)
    check_settings(cfg, cfg.dagger_rounds)
    if cfg.closed_loop_offline_spta < -1:
        raise ValueError(f"closed_loop_offline_spta={cfg.closed_loop_offline_spta}: need ≥ 0, or −1 for spta_rate")


# The string options and the values each may take, checked before anything trains.
CHOICES = {
    "bc_select": ("validation", "last"),
    "mirror_average": ("none", "eval"),
}


def check_choice(cfg: Config, name: str) -> None:
    """A ValueError naming the option, its value and what it may be, unless ``CHOICES`` allows it."""
    value, allowed = getattr(cfg, name), CHOICES[name]
    if value not in allowed:
        raise ValueError(f"{name}={value!r}: expected one of {', '.join(map(repr, allowed))}")


# The phases a checkpoint may name, in order.
PHASES = ("bc", "rounds", "adversarial", "done")


def _train(cfg: Config, client: Client, out: Path, log, pool: str | None, grace: float, scalars: Scalars) -> Path:
    """:func:`train` with its scalar logger open."""
    check_config(cfg)
    val = validation_scenes(client, cfg)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    torch.manual_seed(cfg.torch_seed)
    net = make_net(cfg)
    ckpt_path = out / "checkpoint.pt"
    ckpt = torch.load(ckpt_path, weights_only=False) if ckpt_path.exists() else None
    if ckpt and ckpt.get("phase") not in PHASES:
        raise ValueError(
            f"{ckpt_path}: phase {ckpt.get('phase')!r} of an older version ({REMOVED_AT}); train into a new folder"
        )
    if ckpt:
        net.load_state_dict(ckpt["net"])
        log(f"resuming {out} at phase {ckpt['phase']}, iteration {ckpt.get('iteration', 0)}")
    phase = ckpt["phase"] if ckpt else "bc"
    # Checked before the demonstrations are rendered, so that a wrong prior fails at once.
    prior = load_prior(cfg) if cfg.prior and phase == "bc" else None
    t0 = time.monotonic()
    demos = load_demos(client, cfg)
    log(f"{len(demos)} demonstration transitions from {len(demos.scenes)} scenes ({time.monotonic() - t0:.1f} s)")
    validate = None
    if val:
        log(f"validation: the {cfg.val_split!r} split, {len(val)} scenes × {cfg.val_episodes} episodes")
        validate = lambda n: patiently(  # noqa: E731
            lambda: validation_sr(client, n, cfg, val), grace, log, "validation"
        )
    if phase == "bc":
        if prior is not None:
            net.load_state_dict(prior["net"])
            save_atomic(prior, out / "prior.pt")
            log(f"prior: {cfg.prior} (BC not trained here)")
        elif cfg.algo != "gail":
            train_prior(cfg, net, demos, out, log, validate, scalars)
        phase = {"bc": "done", "closed-loop": "rounds"}.get(cfg.algo, "adversarial")
        save_atomic({"phase": phase, "net": net.state_dict(), "iteration": 0}, ckpt_path)
    if phase == "rounds":
        # Not resumable mid-phase: an interrupted one starts again from the prior.
        snapshots: dict[int, dict] = {}
        rows = train_dagger(cfg, net, demos, client, demos.scenes, validate, log, snapshots=snapshots)
        write_rows(out / "rounds_log.csv", rows, "round")
        for r, state in snapshots.items():
            save_atomic({"config": cfg.to_dict(), "net": state}, out / f"policy_round{r}.pt")
        for row in rows:
            if isinstance(row.get("round"), int):
                scalars.row("rounds", row, row["round"])
        phase = "done"
        save_atomic({"phase": phase, "net": net.state_dict(), "iteration": 0}, ckpt_path)
    if phase == "adversarial":
        adversarial(
            cfg, net, demos, client, out, ckpt if ckpt and ckpt["phase"] == "adversarial" else None, log, validate,
            pool, grace, scalars,
        )  # fmt: skip
    save_atomic({"config": cfg.to_dict(), "net": net.state_dict()}, out / "policy.pt")
    return out / "policy.pt"


def train_prior(cfg: Config, net: ActorCritic, demos: DemoDataset, out: Path, log, validate, scalars) -> None:
    """The BC phase: ``net`` fitted to ``demos``; writes ``bc_log.csv`` and ``prior.pt`` (a BC run
    of its own: the BC baseline), and with ``bc_select=validation`` also ``prior_last.pt``."""
    last: dict = {}
    hist = train_bc(
        net, demos, cfg.bc_epochs, cfg.bc_lr, cfg.batch_size, log, mirror=cfg.bc_mirror, jitter=cfg.bc_jitter,
        validate=validate if cfg.bc_select == "validation" else None, loss=cfg.bc_loss, goal_coef=cfg.bc_goal_coef,
        weight_decay=cfg.bc_weight_decay, last_state=last,
    )  # fmt: skip
    write_rows(out / "bc_log.csv", hist, "epoch", "nll")
    for row in hist:
        scalars.row("bc", row, int(row.get("epoch", 0)))
    # The prior alone is a BC run on the same data: the BC baseline, unless closed-loop left out
    # its offline SPTA paths (`closed_loop_offline_spta`).
    as_bc = replace(cfg, algo="bc", spta_rate=cfg.demo_spta_rate).to_dict()
    save_atomic({"config": as_bc, "net": net.state_dict()}, out / "prior.pt")
    if cfg.bc_select == "validation" and validate is not None:
        # The last epoch beside the validated one.
        save_atomic({"config": as_bc, "net": last}, out / "prior_last.pt")


def make_discriminator(cfg: Config):
    """The adversarial phase's discriminator of ``cfg``: AIRL (illc) or GAIL (gail)."""
    size = (cfg.height, cfg.width)
    if cfg.algo == "gail":
        return GAIL(cfg.use_depth, size, cfg.pool)
    return AIRL(cfg.use_depth, cfg.gamma, size, cfg.pool, cfg.airl_logpi_weight)


def adversarial(
    cfg: Config,
    net: ActorCritic,
    demos: DemoDataset,
    client: Client,
    out: Path,
    ckpt,
    log,
    validate=None,
    pool: str | None = None,
    grace: float = 0.0,
    scalars: Scalars | None = None,
) -> None:
    """PPO against the AIRL (illc) or GAIL (gail) discriminator, rollouts from the training scenes.

    With ``validate(net)`` (SR on the ``val`` split), the policy is validated before the first
    update and every ``cfg.val_every`` iterations, and the best one (the starting weights unless an
    iterate beats them) is what the run keeps: the phase cannot end below its start there; the
    last iterate is also written, as ``policy_last.pt`` (docs/decisions.md: the guard is a
    departure from the paper).
    """
    disc = make_discriminator(cfg)
    opt_pi = torch.optim.Adam(net.parameters(), lr=cfg.ppo_lr)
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
            pool, n, split="train", width=cfg.width, height=cfg.height,
            depth="float32" if cfg.use_depth else "none", seed=cfg.seed + start, autoreset="disabled",
            grace=grace, log=log,
        )  # fmt: skip
        log(f"[{cfg.algo}] rollouts over {len(group.groups)} servers: {group.sizes} envs")
    env = ECMSimTorchEnv(
        n, client=client, split="train", width=cfg.width, height=cfg.height,
        depth=cfg.use_depth, seed=cfg.seed + start, group=group,
    )  # fmt: skip
    best_path = out / "best.pt"
    best_val = ckpt.get("best_val") if ckpt else None
    if validate is not None and best_val is None:
        best_val = validate(net)
        save_atomic({"net": net.state_dict(), "iteration": start}, best_path)
        log(f"[{cfg.algo}] validation SR before the adversarial phase {best_val:.2f}%")
    policy = collector_policy(net)
    collector = Collector(env, policy, frames_per_batch=n * t, total_frames=-1, auto_register_policy_transforms=False)
    expert_rb = demos.replay_buffer(batch_size=cfg.batch_size, seed=cfg.seed)
    # ILLC's BC term on the demonstrations (a departure from the paper); GAIL has no prior to keep.
    bc_coef = cfg.bc_coef if cfg.algo == "illc" else 0.0
    reward_scale = RunningStd()
    if ckpt and "reward_scale" in ckpt:
        reward_scale.__dict__.update(ckpt["reward_scale"])
    log_path = out / "log.csv"
    fields = [
        "iteration", "frames", "minutes", "disc_loss", "d_expert", "d_policy", "adv_reward", "task_reward",
        "episodes", "rollout_sr", "value_loss", "approx_kl", "clip_frac", "bc_mse", "ppo_epochs_run",
        "grad_penalty", "val_sr",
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
        return bc_coef * bc, {"bc_mse": mse.item()}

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
            # Discriminator: expert transitions (label 1) against this rollout (label 0).
            disc_stats = update_discriminator(
                disc,
                opt_d,
                lambda: expert_transitions(expert_rb.sample(), net, d),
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
                extra_loss=bc_term if bc_coef > 0 else None,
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
            if validate is not None and ((it + 1) % cfg.val_every == 0 or it + 1 == cfg.iterations):
                row["val_sr"] = round(validate(net), 2)
                if row["val_sr"] > best_val:
                    best_val = row["val_sr"]
                    save_atomic({"net": net.state_dict(), "iteration": it + 1}, best_path)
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
        # The last iterate beside the validated one: what the phase itself did, unguarded.
        last = {"config": cfg.to_dict(), "net": net.state_dict(), "iteration": done_iterations}
        save_atomic(last, out / "policy_last.pt")
        best = torch.load(best_path, weights_only=False)
        net.load_state_dict(best["net"])
        log(f"[{cfg.algo}] keeping iteration {best['iteration']} (validation SR {best_val:.2f}%)")
