"""The adversarial phase of ``illc`` (PPO against AIRL) and ``gail`` (PPO against GAIL).

Each iteration is :func:`iteration`: a rollout → the discriminator's update → the rollout's
rewards → advantages → PPO's update. What happens around it is a list of hooks, each
``hook(phase, row)`` after an iteration: validation and the guard (``validate``), the CSV log,
the scalars, the progress line, the servers a pool lost or got back (``failover_hook``) and
the checkpoint, in that order, so the checkpoint holds what the others decided.

The guard (a departure from the paper, docs/decisions.md): with a ``val`` split the policy is
validated before the first update and every ``val.every`` iterations, and the best one (the
starting weights unless an iterate beats them) is what the run keeps; the last iterate is also
written, as ``policy_last.pt``.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector

from ..pool import GroupPool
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
from .bc import bc_loss
from .ppo import collector_policy, ppo_update, set_advantages
from .presets import Config
from .progress import bar
from .run import Run, RunFiles, restore_rng

LOG_FIELDS = [
    "iteration", "frames", "minutes", "disc_loss", "d_expert", "d_policy", "adv_reward", "task_reward",
    "episodes", "rollout_sr", "value_loss", "approx_kl", "clip_frac", "bc_mse", "ppo_epochs_run",
    "grad_penalty", "val_sr",
]  # fmt: skip
"""The columns of ``log.csv``, one row an iteration."""


def make_discriminator(cfg: Config):
    """The phase's discriminator of ``cfg``: AIRL (illc) or GAIL (gail)."""
    size, seen = (cfg.net.height, cfg.net.width), cfg.net.observation
    if cfg.algo == "gail":
        return GAIL(cfg.net.use_depth, size, cfg.net.pool, seen)
    return AIRL(cfg.net.use_depth, cfg.ppo.gamma, size, cfg.net.pool, cfg.adversarial.airl_logpi_weight, seen)


@dataclass
class Phase:
    """The adversarial phase's own state: what an iteration updates and the checkpoint keeps."""

    run: Run
    disc: torch.nn.Module
    opt_pi: torch.optim.Optimizer
    opt_d: torch.optim.Optimizer
    expert: object
    """The demonstrations' replay buffer (expert transitions for D and the BC term)."""
    env: ECMSimTorchEnv
    reward_scale: RunningStd = field(default_factory=RunningStd)
    iteration: int = 0
    """Iterations done."""
    best_val: float | None = None
    started: float = field(default_factory=time.monotonic)

    def state(self) -> dict:
        """What the checkpoint holds besides the net."""
        return {
            "iteration": self.iteration,
            "disc": self.disc.state_dict(),
            "opt_pi": self.opt_pi.state_dict(),
            "opt_d": self.opt_d.state_dict(),
            "reward_scale": dict(self.reward_scale.__dict__),
            "best_val": self.best_val,
        }

    def restore(self, saved: dict) -> None:
        """Continues from a checkpoint's :meth:`state` (one written between BC and the first
        iteration holds the prior only)."""
        if "disc" not in saved:
            return
        self.disc.load_state_dict(saved["disc"])
        self.opt_pi.load_state_dict(saved["opt_pi"])
        self.opt_d.load_state_dict(saved["opt_d"])
        self.reward_scale.__dict__.update(saved.get("reward_scale", {}))
        self.iteration = saved["iteration"]
        self.best_val = saved.get("best_val")
        # Mid-phase: the draws after the iteration checkpointed, not those of this phase's setup.
        restore_rng(saved)


def iteration(p: Phase, td: TensorDict) -> dict:
    """One iteration on the rollout ``td`` (``[N, T]``): the discriminator learns expert (1)
    against rollout (0) transitions, the rollout's rewards come from the updated discriminator,
    then its advantages, then PPO's update (value only during ``adversarial.value_warmup``, with
    ILLC's BC term on the demonstrations). Returns the iteration's log row."""
    cfg, net = p.run.cfg, p.run.net
    keys, n, t = net.obs_keys, cfg.rollout.num_envs, cfg.rollout.steps
    flat = td.reshape(-1)
    disc_stats = update_discriminator(
        p.disc,
        p.opt_d,
        lambda: expert_transitions(p.expert.sample(), net),
        lambda: rollout_transitions(flat[torch.randint(len(flat), (cfg.batch_size,))], keys),
        cfg.adversarial.disc_steps,
        cfg.adversarial.disc_gp,
    )
    reward = shaped_rewards(
        p.disc, flat, keys, p.reward_scale, cfg.adversarial.reward_norm, cfg.adversarial.reward_clip,
        p.env.group.episode["max_steps"],
    )  # fmt: skip
    set_advantages(net, flat, reward, (n, t), cfg.ppo.gamma, cfg.ppo.lmbda)
    # ILLC's BC term on the demonstrations (a departure from the paper); GAIL has no prior to keep.
    bc_coef = cfg.adversarial.bc_coef if cfg.algo == "illc" else 0.0

    def bc_term() -> tuple[torch.Tensor, dict]:
        e = p.expert.sample()
        bc, mse, *_ = bc_loss(net, e, e["action"], cfg.bc.loss, False)
        return bc_coef * bc, {"bc_mse": mse.item()}

    ppo_stats = ppo_update(
        net, p.opt_pi, flat, cfg, value_only=p.iteration < cfg.adversarial.value_warmup,
        extra_loss=bc_term if bc_coef > 0 else None,
    )  # fmt: skip
    done = flat["next", "done"].reshape(-1)
    wins = (flat["next", "success"].reshape(-1) & flat["next", "terminated"].reshape(-1)).sum()
    p.iteration += 1
    return {
        "iteration": p.iteration,
        "frames": p.iteration * n * t,
        "minutes": round((time.monotonic() - p.started) / 60, 3),
        "disc_loss": round(disc_stats["disc_loss"], 4),
        "grad_penalty": round(disc_stats["grad_penalty"], 4),
        "d_expert": round(disc_stats["d_expert"], 3),
        "d_policy": round(disc_stats["d_policy"], 3),
        "adv_reward": round(float(reward.mean()), 4),
        "task_reward": round(float(flat["next", "reward"].mean()), 4),
        "episodes": int(done.sum()),
        "rollout_sr": round(100 * float(wins) / max(int(done.sum()), 1), 2),
        **{k: round(v, 5) for k, v in ppo_stats.items()},
    }


Hook = Callable[[Phase, dict], None]


def validate_hook(p: Phase, row: dict) -> None:
    """Every ``val.every`` iterations and at the last: ``val_sr`` into the row, and the iterate
    into ``best.pt`` when it beats the best so far."""
    cfg = p.run.cfg
    if p.run.validate is None or not (p.iteration % cfg.val.every == 0 or p.iteration == cfg.adversarial.iterations):
        return
    row["val_sr"] = round(p.run.validate(p.run.net), 2)
    if row["val_sr"] > p.best_val:
        p.best_val = row["val_sr"]
        p.run.files.weights(RunFiles.BEST, p.run.net.state_dict(), iteration=p.iteration)
    p.run.net.train()


class CsvLog:
    """The hook that appends each row to ``log.csv``: a new file when the phase starts from its
    first iteration, the same file continued when it resumes."""

    def __init__(self, path, fresh: bool):
        fresh = fresh or not path.exists()
        self.file = open(path, "w" if fresh else "a", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=LOG_FIELDS)
        if fresh:
            self.writer.writeheader()

    def __call__(self, p: Phase, row: dict) -> None:
        """Appends ``row``."""
        self.writer.writerow(row)
        self.file.flush()

    def close(self) -> None:
        """Closes the file."""
        self.file.close()


def scalars_hook() -> Hook:
    """The row and the iteration's wall time as scalars (TensorBoard, with ``--logger``)."""
    last = {"t": time.monotonic()}

    def hook(p: Phase, row: dict) -> None:
        now = time.monotonic()
        p.run.scalars.row("adversarial", {**row, "iteration_s": now - last["t"]}, p.iteration)
        last["t"] = now

    return hook


def progress_hook(progress) -> Hook:
    """The progress bar and one log line an iteration."""

    def hook(p: Phase, row: dict) -> None:
        cfg = p.run.cfg
        progress.set_postfix({"D(e)": f"{row['d_expert']:.2f}", "D(p)": f"{row['d_policy']:.2f}",
                              "SR": f"{row['rollout_sr']:.0f}%"})  # fmt: skip
        progress.update()
        p.run.log(
            f"[{cfg.algo} {p.iteration}/{cfg.adversarial.iterations}] frames {row['frames']} D(expert) "
            f"{row['d_expert']:.2f} D(policy) {row['d_policy']:.2f} rollout SR {row['rollout_sr']:.1f}% "
            f"({row['episodes']} episodes) {row['minutes']:.1f} min"
        )

    return hook


def failover_hook(group: GroupPool | None) -> Hook:
    """Logs the pool's servers that went away (their episodes ended as truncated, their envs
    moved) and those its envs went back to."""
    seen = {"lost": 0, "moves": 0}

    def hook(p: Phase, row: dict) -> None:
        lost, moves = getattr(group, "lost_servers", []), getattr(group, "moves", [])
        if len(lost) > seen["lost"]:
            p.run.log(f"[{p.run.cfg.algo}] iteration {p.iteration}: lost server(s) {', '.join(lost[seen['lost']:])}; "
                      "their envs moved")  # fmt: skip
            seen["lost"] = len(lost)
        if len(moves) > seen["moves"]:
            back = "; ".join(moves[seen["moves"] :])
            p.run.log(f"[{p.run.cfg.algo}] iteration {p.iteration}: envs back on a server that joined again: {back}")
            seen["moves"] = len(moves)

    return hook


def checkpoint_hook(p: Phase, row: dict) -> None:
    """The checkpoint after the iteration: a run killed here resumes at the next one."""
    p.run.files.checkpoint("adversarial", p.run.net.state_dict(), **p.state())


def _env(run: Run, start: int) -> tuple[ECMSimTorchEnv, GroupPool | None]:
    cfg = run.cfg
    group = None
    images = cfg.net.observation == "images"
    if run.pool:
        group = GroupPool(
            run.pool, cfg.rollout.num_envs, split="train", width=cfg.net.width, height=cfg.net.height,
            depth="float32" if cfg.net.use_depth else "none", seed=cfg.seed + start, autoreset="same_step",
            grace=run.grace, log=run.log,
        )  # fmt: skip
        run.log(f"[{cfg.algo}] rollouts over {len(group.groups)} servers: {group.sizes} envs")
    env = ECMSimTorchEnv(
        cfg.rollout.num_envs, client=run.client, split="train", width=cfg.net.width, height=cfg.net.height,
        depth=cfg.net.use_depth and images, seed=cfg.seed + start, group=group, observation=cfg.net.observation,
    )  # fmt: skip
    return env, group


def adversarial_phase(run: Run) -> Run:
    """PPO against the discriminator for ``adversarial.iterations`` iterations (or
    ``adversarial.max_minutes``), rollouts from the training scenes, resuming from the
    checkpoint's iteration; then the guard's choice. Returns the run at phase ``done``."""
    cfg, net = run.cfg, run.net
    disc = make_discriminator(cfg)
    opt_pi = torch.optim.Adam(net.parameters(), lr=cfg.ppo.lr)
    opt_d = torch.optim.Adam(disc.parameters(), lr=cfg.adversarial.disc_lr)
    start = run.resume.get("iteration", 0) if "disc" in run.resume else 0
    env, group = _env(run, start)
    p = Phase(run, disc, opt_pi, opt_d, run.demos.replay_buffer(batch_size=cfg.batch_size, seed=cfg.seed), env)
    p.restore(run.resume)
    if run.validate is not None and p.best_val is None:
        p.best_val = run.validate(net)
        run.files.weights(RunFiles.BEST, net.state_dict(), iteration=p.iteration)
        run.log(f"[{cfg.algo}] validation SR before the adversarial phase {p.best_val:.2f}%")
    collector = Collector(
        env, collector_policy(net), frames_per_batch=cfg.rollout.num_envs * cfg.rollout.steps, total_frames=-1,
        auto_register_policy_transforms=False,
    )  # fmt: skip
    progress = bar(cfg.adversarial.iterations, cfg.algo, "iter", initial=min(start, cfg.adversarial.iterations))
    log_csv = CsvLog(run.files.path("log.csv"), fresh=start == 0)
    hooks: list[Hook] = [validate_hook, log_csv, scalars_hook(), progress_hook(progress), failover_hook(group),
                         checkpoint_hook]  # fmt: skip
    p.started = time.monotonic()  # the time limit counts the iterations, not the validation before them
    try:
        for td in collector:
            limit = 60 * cfg.adversarial.max_minutes
            if p.iteration >= cfg.adversarial.iterations or (limit and time.monotonic() - p.started > limit):
                break
            row = iteration(p, td)
            for hook in hooks:
                hook(p, row)
    finally:
        progress.close()
        log_csv.close()
        collector.shutdown()
        env.close()
    best = run.files.load(RunFiles.BEST)
    if run.validate is not None and best is not None:
        # The last iterate beside the validated one: what the phase itself did, unguarded.
        run.files.weights(RunFiles.LAST, net.state_dict(), iteration=p.iteration)
        net.load_state_dict(best["net"])
        run.log(f"[{cfg.algo}] keeping iteration {best['iteration']} (validation SR {p.best_val:.2f}%)")
    # The checkpoint stays the last iteration's, so that a run given more iterations goes on.
    run.phase = "done"
    return run
