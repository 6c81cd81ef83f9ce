#!/usr/bin/env bash
# The main job (README): build, generate the synthetic benchmark v2 (195 scenes: 80 train, the
# paper-shaped 15 test and 100 test-large), print its Table I, start the server, train ILLC with
# the cpu preset (a BC prior on the expert's paths, 32 closed-loop SPTA rounds, then PPO against
# AIRL) and the BC baseline (SPTA@32x and DART's noisy-expert states), evaluate them, ILLC's BC
# and closed-loop priors, the expert, random and the image-only servo on both unseen test splits,
# and print the results tables. Timed alone on the 2-core VM (session 27, this script's seed-0 run):
# ILLC's training 18 min, the BC baseline 21 min more and ≈ 5.5 GB resident (≈ 4.5 min before
# DART, whose 64 rollouts make its data and its run ≈ 4× as long: docs/results.md, session 26),
# the evaluations ≈ 10 min.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
source scripts/setup_python.sh
source scripts/server.sh

out=${ECMSIM_OUT:-out}
seed=${ECMSIM_SEED:-0}        # the benchmark scenes
train_seed=${ILLC_SEED:-$seed}  # the training run (torch, demonstrations, rollouts)
preset=${ILLC_PRESET:-cpu}
cargo build --release -p ecmsim
bin=target/release/ecmsim
illc="$ECMSIM_VENV/bin/illc"

# (Re)generated when missing, of another seed, or of an older format (v1 sets are rejected).
if ! grep -q '^format = 2$' "$out/benchmark/manifest.toml" 2>/dev/null \
  || [ "$(cat "$out/benchmark/.seed" 2>/dev/null)" != "$seed" ]; then
  rm -rf "$out/benchmark"
  "$bin" scenes generate --count 195 --test 15 --test-large 100 --seed "$seed" --out "$out/benchmark"
  echo "$seed" > "$out/benchmark/.seed"
fi
echo "## Benchmark scenes (seed $seed)"
"$bin" scenes stats "$out/benchmark"

port=${ECMSIM_PORT:-7447}
endpoint="tcp/127.0.0.1:$port"
start_server "$out/benchmark" "$endpoint" "$out/serve.log" --renderer auto

run="$out/runs/illc-$preset-seed$train_seed"
bc_run="$out/runs/bc-$preset-seed$train_seed"
echo "## Training ILLC (preset $preset, seed $train_seed) into $run"
"$illc" train --algo illc --preset "$preset" --seed "$train_seed" --server "$endpoint" --out "$run"
# The BC baseline: ILLC's prior learns from the expert's paths alone (its closed-loop rounds
# replace the offline SPTA paths and DART's states), so BC on the augmented demonstrations is a run
# of its own.
echo "## Training the BC baseline (preset $preset, seed $train_seed) into $bc_run"
"$illc" train --algo bc --preset "$preset" --seed "$train_seed" --server "$endpoint" --out "$bc_run"
for split in test test-large; do
  echo "## Evaluation on the unseen $split scenes"
  "$illc" eval --run "$run" --split "$split" --server "$endpoint" > "$run/eval-$split-summary.txt"
  "$illc" eval --run "$bc_run" --split "$split" --server "$endpoint" > "$bc_run/eval-$split-summary.txt"
  for baseline in expert random servo; do
    "$illc" eval --baseline "$baseline" --preset "$preset" --split "$split" --server "$endpoint" \
      --out "$out/runs/$baseline-$split" > /dev/null
  done
done
"$ECMSIM_VENV/bin/python" - "$run" "$out/runs" "$bc_run" <<'PY'
import json, sys
from pathlib import Path
run, runs, bc_run = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
from ecmsim_agents.illc.evaluate import TABLE_HEADER, markdown_row
for split in ("test", "test-large"):
    print(f"\n### {split}\n")
    rows = [("Expert", runs / f"expert-{split}"), ("Random", runs / f"random-{split}"),
            ("Image-only servo", runs / f"servo-{split}"),
            ("BC", bc_run / f"eval-{split}"),
            ("ILLC's BC prior (the expert's paths alone)", run / f"eval-{split}-prior"),
            ("Closed-loop SPTA (before the adversarial phase)", run / f"eval-{split}-closed_loop"),
            ("ILLC", run / f"eval-{split}")]
    print(TABLE_HEADER)
    for name, path in rows:
        if (path / "eval.json").exists():
            print(markdown_row(name, json.loads((path / "eval.json").read_text())))
PY
