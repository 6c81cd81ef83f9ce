"""``illc summarize``: mean ± std across runs (seeds) of evaluations already made, and paired
differences between rows (rliable)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..evaluate import RUNS_HEADER, runs_row


def add_parser(sub) -> argparse.ArgumentParser:
    """The ``summarize`` subcommand's arguments."""
    m = sub.add_parser("summarize", help="mean ± std across runs (seeds) of evaluations already made")
    m.add_argument("rows", nargs="+", metavar="NAME=EVAL[,EVAL...]", help="EVAL: an eval.json or its folder")
    m.add_argument(
        "--compare",
        action="append",
        default=[],
        metavar="A:B",
        help="rows A and B paired by seed (their runs in the same order): A − B with a 95%% CI by a "
        "bootstrap over seeds, then scenes, and P(A > B) (rliable)",
    )
    return m


def run(args) -> int:
    """Prints the table."""
    print(summarize_runs(args.rows, args.compare))
    return 0


def summarize_runs(rows: list[str], compare: list[str] | None = None) -> str:
    """The across-runs table of ``NAME=EVAL[,EVAL...]`` rows (``illc summarize``), then, for each
    ``A:B`` of ``compare``, a table of paired differences (``illc.stats``)."""
    lines = [RUNS_HEADER]
    by_name: dict[str, list[dict]] = {}
    for row in rows:
        name, sep, paths = row.partition("=")
        if not sep or not name or not paths:
            raise SystemExit(f"{row!r}: expected NAME=EVAL[,EVAL...]")
        results = []
        for path in map(Path, paths.split(",")):
            file = path / "eval.json" if path.is_dir() else path
            try:
                results.append(json.loads(file.read_text()))
            except (OSError, json.JSONDecodeError) as e:
                raise SystemExit(f"{row!r}: cannot read {file}: {e}") from e
        lines.append(runs_row(name, results))
        by_name[name] = results
    # Results of state groups and of image groups measure different things: one table is one kind.
    seen = {r.get("observation", "images") for results in by_name.values() for r in results}
    if len(seen) > 1:
        kinds = {n: sorted({r.get("observation", "images") for r in rs}) for n, rs in by_name.items()}
        raise SystemExit(f"the rows mix state and image evaluations ({kinds}): one table is one kind")
    if compare:
        from ..stats import paired_difference, probability_of_improvement

        lines += ["", COMPARE_HEADER]
        for pair in compare:
            a, sep, b = pair.partition(":")
            if not sep or a not in by_name or b not in by_name:
                raise SystemExit(f"--compare {pair!r}: expected A:B with A and B row names ({', '.join(by_name)})")
            try:
                diff = paired_difference(by_name[a], by_name[b])
                poi = probability_of_improvement(by_name[a], by_name[b])
            except ValueError as e:
                raise SystemExit(f"--compare {pair!r}: {e}") from e
            lines.append(f"| {a} − {b} | {len(by_name[a])} | {diff} | {poi} |")
    return "\n".join(lines)


COMPARE_HEADER = (
    "| paired by seed | runs | SR difference (points) [95 % CI] | P(improvement) [95 % CI] |\n|---|---|---|---|"
)
