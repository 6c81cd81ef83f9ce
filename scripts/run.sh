#!/usr/bin/env bash
# The main job (README): build, generate the synthetic benchmark (95 scenes, 80 train / 15 test),
# print its Table I, start the server, train ILLC with the cpu preset (BC prior, then PPO against
# AIRL), evaluate it, its BC prior, the expert and random on the unseen test scenes, and print the
# results table. About 20-30 minutes on a 2-core machine.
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

if [ ! -f "$out/benchmark/manifest.toml" ] || [ "$(cat "$out/benchmark/.seed" 2>/dev/null)" != "$seed" ]; then
  "$bin" scenes generate --count 95 --test 15 --seed "$seed" --out "$out/benchmark"
  echo "$seed" > "$out/benchmark/.seed"
fi
echo "## Benchmark scenes (seed $seed)"
"$bin" scenes stats "$out/benchmark"

port=${ECMSIM_PORT:-7447}
endpoint="tcp/127.0.0.1:$port"
start_server "$out/benchmark" "$endpoint" "$out/serve.log" --renderer auto

run="$out/runs/illc-$preset-seed$train_seed"
echo "## Training ILLC (preset $preset, seed $train_seed) into $run"
"$illc" train --algo illc --preset "$preset" --seed "$train_seed" --server "$endpoint" --out "$run"
echo "## Evaluation on the unseen test scenes"
"$illc" eval --run "$run" --split test --server "$endpoint" > "$run/eval-summary.txt"
"$illc" eval --baseline expert --preset "$preset" --server "$endpoint" --out "$out/runs/expert" > /dev/null
"$illc" eval --baseline random --preset "$preset" --server "$endpoint" --out "$out/runs/random" > /dev/null
"$ECMSIM_VENV/bin/python" - "$run" "$out/runs" <<'PY'
import json, sys
from pathlib import Path
run, runs = Path(sys.argv[1]), Path(sys.argv[2])
from ecmsim_agents.illc.evaluate import TABLE_HEADER, evaluate, markdown_row
rows = [("Expert", runs / "expert" / "eval.json"), ("Random", runs / "random" / "eval.json"),
        ("BC (the prior)", run / "eval-test-prior" / "eval.json"), ("ILLC", run / "eval-test" / "eval.json")]
print(TABLE_HEADER)
for name, path in rows:
    if path.exists():
        print(markdown_row(name, json.loads(path.read_text())))
PY
