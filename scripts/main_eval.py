"""The main job's evaluations and tables (scripts/run.sh): each trained method and the expert,
random and image-only servo baselines on ``test`` and ``test-large``, in one process and over one
connection, so that the job pays for Python, torch and the Zenoh session once rather than 14 times.

    python scripts/main_eval.py RUNS TAG ENDPOINT EPISODES EPISODES_LARGE [PRESET]

RUNS/ALGO-TAG are the trained runs (ALGO: bc, gail, illc, closed-loop); each gets its
``eval-SPLIT`` folder, the baselines RUNS/BASELINE-SPLIT, exactly as ``illc eval --no-prior``
writes them. Every evaluation is made again (a run may have been trained again, or the episode
counts changed).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from ecmsim_agents.client import Client
from ecmsim_agents.illc.commands.eval import eval_baseline, eval_run
from ecmsim_agents.illc.evaluate import TABLE_HEADER, markdown_row
from ecmsim_agents.illc.presets import preset

METHODS = (("BC", "bc"), ("GAIL", "gail"), ("ILLC", "illc"), ("Closed-loop SPTA (ours)", "closed-loop"))
BASELINES = (("Expert", "expert"), ("Random", "random"), ("Image-only servo", "servo"))


def main(runs: Path, tag: str, endpoint: str, episodes: int, episodes_large: int, preset_name: str) -> int:
    """Evaluates every method and baseline on both splits, then prints one table per split."""
    torch.set_num_threads(max(1, torch.get_num_threads()))
    cfg = preset(preset_name)
    splits = {"test": episodes, "test-large": episodes_large}
    with Client(endpoint, timeout=120.0) as client:
        for split, n in splits.items():
            print(f"## Evaluation on the unseen {split} scenes ({n} episodes a scene)", file=sys.stderr)
            for _, algo in METHODS:
                eval_run(client, runs / f"{algo}-{tag}", split, n)
            for _, which in BASELINES:
                eval_baseline(client, which, cfg, split, n, runs / f"{which}-{split}")
    for split in splits:
        print(f"\n### {split}\n")
        print(TABLE_HEADER)
        rows = [(name, runs / f"{which}-{split}") for name, which in BASELINES]
        rows += [(name, runs / f"{algo}-{tag}" / f"eval-{split}") for name, algo in METHODS]
        for name, path in rows:
            print(markdown_row(name, json.loads((path / "eval.json").read_text())))
    return 0


if __name__ == "__main__":
    if len(sys.argv) not in (6, 7):
        sys.exit(__doc__.strip().splitlines()[3].strip())
    a = sys.argv[1:]
    sys.exit(main(Path(a[0]), a[1], a[2], int(a[3]), int(a[4]), a[5] if len(a) == 6 else "cpu"))
