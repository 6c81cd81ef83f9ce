"""``illc train``: one method into a run folder (resuming what is there), optionally evaluated."""

from __future__ import annotations

import argparse
from pathlib import Path

from ...client import Client
from ..evaluate import TABLE_HEADER, markdown_row
from ..presets import PRESETS
from ..progress import log_line
from ..scalars import LOGGERS
from ..train import train
from .common import config_from_args, overrides, server_args
from .eval import eval_run


def add_parser(sub) -> argparse.ArgumentParser:
    """The ``train`` subcommand's arguments."""
    t = sub.add_parser("train", help="train one algorithm")
    t.add_argument(
        "--algo",
        default="illc",
        help="bc, gail, illc: the paper's methods; closed-loop: ours (closed-loop SPTA; docs/decisions.md)",
    )
    t.add_argument("--preset", choices=list(PRESETS), default="cpu")
    t.add_argument("--out", required=True, type=Path)
    t.add_argument("--eval", action="store_true", help="evaluate on the test split afterwards")
    t.add_argument(
        "--prior",
        type=Path,
        metavar="PRIOR.pt",
        help="start from this BC prior (a bc run's prior.pt) instead of training one: ILLC's adversarial "
        "phase alone, or closed-loop's rounds",
    )
    t.add_argument(
        "--logger",
        choices=list(LOGGERS),
        default="csv",
        help="csv: the CSV logs (default); tensorboard: also TensorBoard scalars in OUT/tensorboard",
    )
    t.add_argument(
        "--grace",
        type=float,
        default=120.0,
        metavar="SECONDS",
        help="with --server: how long a run waits for a server that went away (restarted, or its "
        "envs' new home) before it ends (default 120)",
    )
    server_args(t)
    overrides(t)
    return t


def run(args, client: Client, found: list[dict]) -> int:
    """Trains ``config_from_args(args)`` into ``--out`` (``found``: the live servers behind
    ``--server``, which share the rollouts)."""
    cfg = config_from_args(args)
    # Rollouts over every server behind --server that hosts the training scenes; with one,
    # the pool is what lets a run wait for it to come back.
    hosting = [s for s in found if s["info"]["splits"].get("train")]
    pool = args.server if hosting else None
    if len(hosting) > 1:
        log_line(f"{len(hosting)} servers host the training scenes: the rollouts use them all")
    if pool:
        log_line(f"a server that goes away is waited for up to {args.grace:.0f} s (--grace)")
    train(cfg, client, args.out, pool=pool, grace=args.grace if pool else 0.0, logger=args.logger)
    log_line(f"trained {cfg.algo} into {args.out}")
    if args.eval:
        r = eval_run(client, args.out, "test", cfg.eval.episodes)
        print(TABLE_HEADER)
        print(markdown_row(cfg.algo, r))
    return 0
