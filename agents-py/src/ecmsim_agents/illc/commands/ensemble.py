"""``illc ensemble``: finished runs of one method, other seeds of it, made into one policy that
acts with the mean of their actions (illc/ensemble.py); ``illc eval --run OUT`` evaluates it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..ensemble import write_ensemble
from ..progress import log_line


def add_parser(sub) -> argparse.ArgumentParser:
    """The ``ensemble`` subcommand's arguments."""
    e = sub.add_parser(
        "ensemble", help="K finished runs of one method (other seeds) acting as one policy: the mean of their actions"
    )
    e.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="finished runs (each with its policy.pt)")
    e.add_argument("--out", type=Path, required=True, help="the ensemble's folder (policy.pt, ensemble.json)")
    return e


def run(args) -> int:
    """Writes the ensemble; bad input (a member unfinished, of another method or setting, a repeated
    seed) is one line and nothing is written."""
    try:
        manifest = write_ensemble(args.runs, args.out)
    except ValueError as e:
        print(f"illc ensemble: {e}", file=sys.stderr)
        return 1
    seeds = ", ".join(str(m["seed"]) for m in manifest["members"])
    log_line(f"wrote {args.out}: {manifest['name']} (seeds {seeds}); evaluate it with `illc eval --run {args.out}`")
    return 0
