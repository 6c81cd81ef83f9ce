"""``illc plots``: a run's learning curves, trajectories, frame strips, t-SNE and value frames."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ...client import Client
from ..ensemble import ENSEMBLE_FILE
from ..train import load_policy
from .common import server_args


def add_parser(sub) -> argparse.ArgumentParser:
    """The ``plots`` subcommand's arguments."""
    f = sub.add_parser("plots", help="learning curves, trajectories, frame strips, t-SNE, value frames of a run")
    f.add_argument("--run", required=True, type=Path)
    f.add_argument("--scene", help="test scene for the trajectories (default: the first)")
    f.add_argument("--out", type=Path, help="default: RUN/figures")
    server_args(f)
    return f


def check(args) -> int | None:
    """Refuses a run without a trained policy before a server is contacted."""
    if (args.run / ENSEMBLE_FILE).exists():
        print(f"illc plots: {args.run} is an ensemble (illc ensemble), with no one network to draw: "
              "plot one of its members", file=sys.stderr)  # fmt: skip
        return 1
    if not (args.run / "policy.pt").is_file():
        print(f"illc plots: {args.run} holds no trained policy (no policy.pt): train it first with "
              f"`illc train --out {args.run}`", file=sys.stderr)  # fmt: skip
        return 1
    return None


def run(args, client: Client, found: list[dict]) -> int:
    """Draws the figures into ``--out`` (default ``RUN/figures``) and prints their paths."""
    from ..figures import learning_curves, trajectories, tsne

    info = client.info()
    test = info["splits"].get("test") or []
    names = [s["name"] for s in info["scenes"]]
    if not test:
        raise SystemExit("the server has no test split (the figures draw its scenes): serve a set with one")
    if args.scene and args.scene not in names:
        raise SystemExit(f"--scene {args.scene}: no such scene on the server; give one of {', '.join(test)}")
    net, cfg = load_policy(args.run)
    if cfg.net.observation == "state":
        raise SystemExit(f"{args.run} is a state run: the figures draw what a policy sees, and it sees no images")
    out = args.out or args.run / "figures"
    out.mkdir(parents=True, exist_ok=True)
    paths = [learning_curves(args.run, out)]
    paths += trajectories(client, net, cfg, out, args.scene or test[0])
    paths.append(tsne(client, net, cfg, out, test[:5]))
    for p in paths:
        print(p)
    return 0
