"""Training runs as a list of phases: the BC prior (``bc``), closed-loop's rounds (``rounds``), the
adversarial phase of ``illc`` and ``gail`` (``adversarial``, illc/adversarial_phase.py). Each
phase takes the :class:`~.run.Run`, trains its net, checkpoints the next phase and returns it,
so an interrupted run resumes at the phase (and the adversarial iteration) it reached. Every
choice inside a run (BC's epoch, the adversarial phase's guard) reads the ``val`` split and
nothing else. The run folder's files: illc/run.py.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path

import torch

from ..client import Client
from ..demos import DemoDataset
from ..pool import patiently
from .adversarial_phase import adversarial_phase, make_discriminator
from .bc import train_bc
from .dagger import check_settings, train_dagger
from .ensemble import ENSEMBLE_FILE, EnsembleNet
from .evaluate import evaluate, net_policy
from .nets import ActorCritic
from .presets import ALGOS, REMOVED_ALGOS, REMOVED_AT, Config
from .progress import log_line
from .run import PHASES, Run, RunFileError, RunFiles, read_file, restore_rng
from .scalars import Scalars

__all__ = [
    "PHASES", "check_config", "load_demos", "load_policy", "load_prior", "make_discriminator", "make_net", "train",
    "validation_scenes", "validation_sr",
]  # fmt: skip


def make_net(cfg: Config) -> ActorCritic:
    """The actor-critic of a config."""
    return ActorCritic(
        cfg.net.use_depth,
        list(cfg.net.channels),
        cfg.net.hidden,
        size=(cfg.net.height, cfg.net.width),
        pool=cfg.net.pool,
        coord_conv=cfg.net.coord_conv,
        strides=list(cfg.net.strides) or None,
        goal_head=cfg.bc.goal_coef > 0,
        use_rgb=cfg.net.use_rgb,
        observation=cfg.net.observation,
    )


def load_policy(run: Path, file: str = "policy.pt") -> tuple[ActorCritic, Config]:
    """The trained network of a finished run (``prior.pt``: its BC prior); of an ensemble's
    folder, its :class:`~.ensemble.EnsembleNet`."""
    blob = read_file(run / file)
    if "config" not in blob or not ({"net", "ensemble"} & set(blob)):
        raise RunFileError(f"{run / file}: holds no trained network (a checkpoint, or another program's file)")
    cfg = Config.from_dict(blob["config"], str(run / file))
    if "ensemble" in blob:  # `illc ensemble`: its members, each as deployed, act together
        ens = EnsembleNet([deployed_net(cfg, entry["net"]) for entry in blob["ensemble"]])
        return ens.eval(), cfg
    return deployed_net(cfg, blob["net"]), cfg


def deployed_net(cfg: Config, state: dict) -> ActorCritic:
    """The network of ``cfg`` with the weights ``state``, as a finished run's policy is deployed
    (evaluation mode, its mirrored-view average as the config says)."""
    net = make_net(cfg)
    net.load_state_dict(state)
    net.eval()
    net.mirror_average = cfg.eval.mirror_average != "none"
    return net


def load_prior(cfg: Config) -> dict:
    """The ``{"config", "net"}`` of ``cfg.prior``, checked against ``cfg`` (its ``net`` section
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
        if "ensemble" in blob:
            raise ValueError(f"prior {path}: an ensemble's weights (illc ensemble); give one of its members' prior.pt")
        state = blob["net"]
        theirs = Config.from_dict(blob["config"], str(path))
    except ValueError:
        raise
    except Exception as e:
        raise ValueError(f"prior {path}: not a saved prior ({type(e).__name__}: {e})") from e
    differ = [
        f"net.{f.name}={getattr(theirs.net, f.name)!r} (this run: {getattr(cfg.net, f.name)!r})"
        for f in fields(cfg.net)
        if getattr(theirs.net, f.name) != getattr(cfg.net, f.name)
    ]
    if (theirs.bc.goal_coef > 0) != (cfg.bc.goal_coef > 0):
        differ.append(
            f"goal head {'with' if theirs.bc.goal_coef > 0 else 'without'} (bc.goal_coef={theirs.bc.goal_coef})"
        )
    if differ:
        raise ValueError(f"prior {path} does not fit this run: its " + ", ".join(differ))
    return {"config": theirs.to_dict(), "net": state}


def validation_scenes(client: Client, cfg: Config) -> list[str]:
    """The scenes of ``cfg.val.split`` on the server (none when it is ``""``). A scene set without
    that split is refused where a choice needs it (the adversarial phase's guard, BC's
    ``bc.select = "validation"``), with how to get one; elsewhere nothing is validated."""
    if not cfg.val.split:
        return []
    if cfg.val.split in ("train", "test", "test-large"):
        raise ValueError(
            f"val.split={cfg.val.split!r}: choices read a split of their own, never a training or test split"
        )
    splits = client.info()["splits"]
    if splits.get(cfg.val.split):
        return list(splits[cfg.val.split])
    if cfg.algo in ("illc", "gail") or (cfg.bc.select == "validation" and cfg.algo != "gail"):
        raise ValueError(
            f"the server's scenes have no {cfg.val.split!r} split (splits: {', '.join(sorted(splits))}): generate them "
            "with `ecmsim scenes generate --val 20 …`, or train without validation (--set val.split='\"\"')"
        )
    return []


def validation_sr(client: Client, net: ActorCritic, cfg: Config, scenes: list[str]) -> float:
    """SR (%) of the deterministic policy on the validation scenes, from their canonical
    evaluation starts (the same starts every time, so values are comparable across a run)."""
    net.eval()
    r = evaluate(
        client, net_policy(net), episodes=cfg.val.episodes, num_envs=cfg.eval.envs, width=cfg.net.width,
        height=cfg.net.height, depth=cfg.net.use_depth, scenes=scenes, show=False, observation=cfg.net.observation,
    )  # fmt: skip
    return float(r["summary"]["success_rate"]["mean"])


def load_demos(client: Client, cfg: Config) -> DemoDataset:
    """The training split's expert + SPTA demonstrations (``cfg.demo_spta_rate`` SPTA paths per
    scene; the first ``bc.demo_scenes`` scenes when it is set), rendered by the server (or, for a
    state run, their states)."""
    scenes = None
    if cfg.bc.demo_scenes:
        train_scenes = client.info()["splits"].get("train", [])
        if cfg.bc.demo_scenes > len(train_scenes):
            raise ValueError(f"bc.demo_scenes={cfg.bc.demo_scenes}: the server has {len(train_scenes)} training scenes")
        scenes = list(train_scenes[: cfg.bc.demo_scenes])
    return DemoDataset.from_server(
        client,
        split="train",
        scenes=scenes,
        rate=cfg.demo_spta_rate,
        seed=cfg.seed,
        width=cfg.net.width,
        height=cfg.net.height,
        depth=cfg.net.use_depth,
        observation=cfg.net.observation,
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
    if (out / ENSEMBLE_FILE).exists():
        raise ValueError(f"{out} is an ensemble's folder (illc ensemble): train into a folder of its own")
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
    check_settings(cfg, cfg.rounds.count)
    if cfg.net.observation == "state":
        if cfg.algo == "closed-loop":
            raise ValueError("net.observation='state' trains bc, gail and illc (closed-loop labels rendered frames)")
        if cfg.bc.jitter:
            raise ValueError(f"bc.jitter={cfg.bc.jitter}: colour jitter needs images (net.observation='state')")
    if cfg.bc.demo_scenes < 0:
        raise ValueError(f"bc.demo_scenes={cfg.bc.demo_scenes}: need ≥ 0 (0 = every training scene)")
    if cfg.rounds.offline_spta < -1:
        raise ValueError(f"rounds.offline_spta={cfg.rounds.offline_spta}: need ≥ 0, or −1 for bc.spta_rate")


# The string options and the values each may take, checked before anything trains.
CHOICES = {
    "net.observation": ("images", "state"),
    "bc.select": ("validation", "last"),
    "bc.loss": ("mse", "nll"),
    "net.pool": ("flatten", "spatial"),
    "adversarial.reward_norm": ("std", "std_or_mean"),
    "eval.mirror_average": ("none", "eval"),
}


def check_choice(cfg: Config, name: str) -> None:
    """A ValueError naming the option, its value and what it may be, unless ``CHOICES`` allows it."""
    value, allowed = cfg.get(name), CHOICES[name]
    if value not in allowed:
        raise ValueError(f"{name}={value!r}: expected one of {', '.join(map(repr, allowed))}")


def bc_phase(run: Run) -> Run:
    """The BC prior: ``net`` fitted to the demonstrations (or the given ``prior`` loaded), written
    as ``prior.pt`` (a BC run of its own: the BC baseline) with ``bc_log.csv``, and with
    ``bc.select = validation`` also ``prior_last.pt``. GAIL starts from random weights and skips
    it. Moves to the algorithm's next phase."""
    cfg, net = run.cfg, run.net
    # The prior alone is a BC run on the same data: the BC baseline, unless closed-loop left out
    # its offline SPTA paths (`rounds.offline_spta`).
    as_bc = cfg.updated({"algo": "bc", "bc.spta_rate": cfg.demo_spta_rate})
    if cfg.prior:
        prior = load_prior(cfg)
        net.load_state_dict(prior["net"])
        run.files.weights(RunFiles.PRIOR, prior["net"], Config.from_dict(prior["config"]))
        run.log(f"prior: {cfg.prior} (BC not trained here)")
    elif cfg.algo != "gail":
        last: dict = {}
        validated = cfg.bc.select == "validation" and run.validate is not None
        hist = train_bc(
            net, run.demos, cfg.bc.epochs, cfg.bc.lr, cfg.batch_size, run.log, mirror=cfg.bc.mirror,
            jitter=cfg.bc.jitter, validate=run.validate if cfg.bc.select == "validation" else None,
            loss=cfg.bc.loss, goal_coef=cfg.bc.goal_coef, weight_decay=cfg.bc.weight_decay, last_state=last,
        )  # fmt: skip
        run.files.rows("bc_log.csv", hist, "epoch", "nll")
        for row in hist:
            run.scalars.row("bc", row, int(row.get("epoch", 0)))
        run.files.weights(RunFiles.PRIOR, net.state_dict(), as_bc)
        if validated:
            run.files.weights(RunFiles.PRIOR_LAST, last, as_bc)  # the last epoch beside the validated one
    return run.advance(NEXT_PHASE[cfg.algo], iteration=0)


def rounds_phase(run: Run) -> Run:
    """Closed-loop's rounds (illc/dagger.py), with ``rounds_log.csv`` and the weights of the rounds
    ``rounds.snapshots`` names. Not resumable mid-phase: an interrupted one starts again from the
    prior, and with the checkpoint's random state repeats what the uninterrupted run does."""
    snapshots: dict[int, dict] = {}
    rows = train_dagger(
        run.cfg, run.net, run.demos, run.client, run.demos.scenes, run.validate, run.log, snapshots=snapshots
    )
    run.files.rows("rounds_log.csv", rows, "round")
    for r, state in snapshots.items():
        run.files.weights(RunFiles.round(r), state)
    for row in rows:
        if isinstance(row.get("round"), int):
            run.scalars.row("rounds", row, row["round"])
    return run.advance("done", iteration=0)


# After the BC phase, by algorithm; then each phase names the next, until "done".
NEXT_PHASE = {"bc": "done", "closed-loop": "rounds", "illc": "adversarial", "gail": "adversarial"}
PHASE_STEPS: dict[str, Callable[[Run], Run]] = {
    "bc": bc_phase,
    "rounds": rounds_phase,
    "adversarial": adversarial_phase,
}
"""What each phase of ``PHASES`` runs (``done`` runs nothing)."""


def _start(cfg: Config, client: Client, out: Path, log, pool: str | None, grace: float, scalars: Scalars) -> Run:
    """The run's state at the phase its checkpoint names (``bc`` for a new run)."""
    check_config(cfg)
    if pool and cfg.net.observation == "state":
        raise ValueError(
            "net.observation='state' trains on one server: a pool's groups serve images (leave --pool out)"
        )
    val = validation_scenes(client, cfg)
    files = RunFiles(out, cfg)
    files.config()
    torch.manual_seed(cfg.torch_seed)
    net = make_net(cfg)
    ckpt = files.load(RunFiles.CHECKPOINT) or {}
    if ckpt and ckpt.get("phase") not in PHASES:
        raise ValueError(
            f"{files.path(RunFiles.CHECKPOINT)}: phase {ckpt.get('phase')!r} of an older version ({REMOVED_AT}); "
            "train into a new folder"
        )
    if ckpt:
        net.load_state_dict(ckpt["net"])
        log(f"resuming {out} at phase {ckpt['phase']}, iteration {ckpt.get('iteration', 0)}")
    phase = ckpt.get("phase", "bc")
    if cfg.prior and phase == "bc":
        load_prior(cfg)  # checked before the demonstrations are rendered, so that a wrong prior fails at once
    t0 = time.monotonic()
    demos = load_demos(client, cfg)
    log(f"{len(demos)} demonstration transitions from {len(demos.scenes)} scenes ({time.monotonic() - t0:.1f} s)")
    validate = None
    if val:
        log(f"validation: the {cfg.val.split!r} split, {len(val)} scenes × {cfg.val.episodes} episodes")

        def validate(n: ActorCritic) -> float:
            return patiently(lambda: validation_sr(client, n, cfg, val), grace, log, "validation")

    state = {k: v for k, v in ckpt.items() if k not in ("phase", "net")}
    # Last, after everything the resumed start draws that the uninterrupted run drew earlier.
    restore_rng(ckpt)
    return Run(cfg, client, files, net, demos, log, scalars, validate, pool, grace, phase, state)


def _train(cfg: Config, client: Client, out: Path, log, pool: str | None, grace: float, scalars: Scalars) -> Path:
    """:func:`train` with its scalar logger open: the phases from the checkpoint's on, then ``policy.pt``."""
    run = _start(cfg, client, out, log, pool, grace, scalars)
    while run.phase != "done":
        run = PHASE_STEPS[run.phase](run)
    return run.files.weights(RunFiles.POLICY, run.net.state_dict())
