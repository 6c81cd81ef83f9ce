"""``illc experiment``: the paper's Table II (``compare``) or Table III (``ablation``) in one
command, on the ``test`` split (one seed; the tables across seeds: bench/v2_results.sh)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ...client import Client
from ..evaluate import TABLE_HEADER, markdown_row
from ..presets import PRESETS
from ..progress import log_line
from ..train import train
from .common import config_from_args, overrides, positive, server_args
from .eval import eval_baseline, eval_run


def add_parser(sub) -> argparse.ArgumentParser:
    """The ``experiment`` subcommand's arguments."""
    x = sub.add_parser("experiment", help="the paper's Table II (compare) or Table III (ablation)")
    x.add_argument("which", choices=["compare", "ablation"])
    x.add_argument("--preset", choices=list(PRESETS), default="cpu")
    x.add_argument("--out", required=True, type=Path)
    x.add_argument("--episodes", type=positive)
    server_args(x)
    overrides(x)
    return x


def run(args, client: Client, found: list[dict]) -> int:
    """Trains and evaluates the rows of Table II or III; writes ``<out>/table.md`` and ``.json``."""
    base = config_from_args(args)
    episodes = args.episodes or base.eval.episodes
    if args.which == "compare":
        rows = [
            ("Expert", None),
            ("Random", None),
            ("BC", base.updated({"algo": "bc"})),
            ("GAIL", base.updated({"algo": "gail"})),
        ]
        rows.append(("ILLC", base.updated({"algo": "illc"})))
        rows.append(("Closed-loop SPTA (ours)", base.updated({"algo": "closed-loop"})))
    else:
        rows = [
            # The paper's Table III, of the paper's ILLC (SPTA@32x offline).
            ("ILLC", base.updated({"algo": "illc"})),
            ("SPTA@8x", base.updated({"algo": "illc", "bc.spta_rate": 8})),
            ("w/o SPTA", base.updated({"algo": "illc", "bc.spta_rate": 0})),
            ("w/o prior policy", base.updated({"algo": "illc", "bc.epochs": 0})),
            ("w/o depth", base.updated({"algo": "illc", "net.use_depth": False})),
        ]
    results = {}
    lines = [TABLE_HEADER]
    for name, cfg in rows:
        slug = name.lower().replace(" ", "-").replace("/", "").replace("(", "").replace(")", "").replace("@", "")
        if cfg is None:
            r = eval_baseline(client, name.lower(), base, "test", episodes, args.out / slug)
        else:
            run = args.out / slug
            if not (run / "policy.pt").exists():
                train(cfg, client, run)
            r = eval_run(client, run, "test", episodes, name)
        results[name] = r["summary"]
        lines.append(markdown_row(name, r))
        log_line(lines[-1])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    (args.out / "table.json").write_text(json.dumps(results, indent=2))
    print("\n".join(lines))
    return 0
