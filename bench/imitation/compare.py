"""Side by side: runs of the referee (`train.py`) and of our learner, paired by seed, on ``val``.

    python bench/imitation/compare.py out/referee/*/result.json [--markdown]

Each ``result.json`` names its implementation (``imitation`` or ``ecmsim``), algorithm, seed,
demonstrations, frame budget and observation mode. Runs are compared only when those agree,
seeds aside: a comparison whose runs learned from other demonstrations, for another number of
frames or from other observations is refused with the field that differs, as is one whose
methods were not run on the same seeds (pairing needs both). Runs with only numpy and the
standard library, so that either venv can print the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

SHARED = ("observation", "image_size")
"""Fields every run of a comparison must share (a state run's image size is None)."""
PER_METHOD = ("frames", "bc_epochs")
"""Fields the runs of one method (implementation, algorithm) must share across its seeds."""


class Refused(ValueError):
    """Runs that cannot be compared, with the reason."""


def check(results: list[dict]) -> dict[tuple[str, str], dict[int, dict]]:
    """Groups the runs by method, ``{(impl, algo): {seed: result}}``, or raises :class:`Refused`."""
    if not results:
        raise Refused("no runs to compare")
    for field in SHARED:
        values = {json.dumps(r.get(field)): r.get(field) for r in results}
        if len(values) > 1:
            raise Refused(f"the runs differ in {field}: {sorted(map(str, values.values()))}")
    demos = {(r["demos"]["scenes"], r["demos"]["rate"]) for r in results}
    if len(demos) > 1:
        raise Refused(f"the runs learned from other demonstrations (scenes, SPTA rate): {sorted(demos)}")
    for seed in {r["seed"] for r in results}:
        same = {(r["demos"]["seed"], r["demos"]["trajectories"]) for r in results if r["seed"] == seed}
        if len(same) > 1:
            raise Refused(f"seed {seed}: the runs' demonstrations differ (demo seed, paths): {sorted(same)}")
    methods: dict[tuple[str, str], dict[int, dict]] = defaultdict(dict)
    for r in results:
        key = (r["impl"], r["algo"] + (f" ({r['variant']})" if r.get("variant") else ""))
        if r["seed"] in methods[key]:
            raise Refused(f"{key[0]} {key[1]}: two runs of seed {r['seed']}")
        methods[key][r["seed"]] = r
    for key, runs in methods.items():
        for field in PER_METHOD:
            values = {r.get(field) for r in runs.values()}
            if len(values) > 1:
                raise Refused(f"{key[0]} {key[1]}: its runs differ in {field}: {sorted(values)}")
    seeds = {key: sorted(runs) for key, runs in methods.items()}
    if len({tuple(s) for s in seeds.values()}) > 1:
        raise Refused(f"the methods were not run on the same seeds: {seeds}")
    return dict(methods)


def success(r: dict, which: str = "final") -> float:
    """A run's ``val`` success rate (%), mean over scenes."""
    return float(r["val"][which]["summary"]["success_rate"]["mean"])


def paired_ci(diffs: np.ndarray, rng: np.random.Generator, n: int = 10_000) -> tuple[float, float]:
    """95 % percentile bootstrap CI of the mean of paired per-seed differences."""
    if len(diffs) < 2:
        return float("nan"), float("nan")
    means = rng.choice(diffs, (n, len(diffs))).mean(1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def table(methods: dict[tuple[str, str], dict[int, dict]]) -> str:
    """The markdown tables: SR per seed and mean ± std per method; then each adversarial method
    against its own prior, where the run holds one (AIRL − its BC prior, paired within runs); then
    each method run by both implementations, ours against the referee's, paired by seed."""
    rng = np.random.default_rng(0)
    lines = [
        "| implementation | method | seeds | val SR per seed (%) | val SR (%) |",
        "|---|---|---|---|---|",
    ]
    for (impl, algo), runs in sorted(methods.items()):
        v = np.array([success(runs[s]) for s in sorted(runs)])
        std = v.std(ddof=1) if len(v) > 1 else 0.0
        per = ", ".join(f"{x:.1f}" for x in v)
        lines.append(f"| {impl} | {algo} | {len(v)} | {per} | {v.mean():.2f} ± {std:.2f} |")
    lines += [
        "",
        "| implementation | method − its prior | mean (pts) | 95 % CI |",
        "|---|---|---|---|",
    ]
    for (impl, algo), runs in sorted(methods.items()):
        if algo == "bc" or not all("prior" in r["val"] for r in runs.values()):
            continue
        d = np.array([success(runs[s]) - success(runs[s], "prior") for s in sorted(runs)])
        lo, hi = paired_ci(d, rng)
        ci = f"[{lo:+.2f}, {hi:+.2f}]" if len(d) > 1 else "– (one seed)"
        lines.append(f"| {impl} | {algo} − prior | {d.mean():+.2f} | {ci} |")
    by_impl = {impl: {algo for i, algo in methods if i == impl} for impl in ("ecmsim", "imitation")}
    pairs = sorted(by_impl["ecmsim"] & by_impl["imitation"])
    if pairs:
        lines += [
            "",
            "| method | ecmsim − imitation, paired by seed (pts) | 95 % CI |",
            "|---|---|---|",
        ]
    for algo in pairs:
        ours, theirs = methods[("ecmsim", algo)], methods[("imitation", algo)]
        d = np.array([success(ours[s]) - success(theirs[s]) for s in sorted(ours)])
        lo, hi = paired_ci(d, rng)
        ci = f"[{lo:+.2f}, {hi:+.2f}]" if len(d) > 1 else "– (one seed)"
        lines.append(f"| {algo} | {d.mean():+.2f} | {ci} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results", nargs="+", type=Path, help="result.json files")
    args = p.parse_args(argv)
    try:
        methods = check([json.loads(f.read_text()) for f in args.results])
    except Refused as e:
        print(f"compare: refused: {e}", file=sys.stderr)
        return 2
    print(table(methods))
    return 0


if __name__ == "__main__":
    sys.exit(main())
