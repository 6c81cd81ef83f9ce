#!/usr/bin/env bash
# The main job (README): build, generate the synthetic benchmark v2 (215 scenes: 80 train, 20 val,
# the paper-shaped 15 test and 100 test-large), print its Table I, start the server, train one
# seed of each method with the cpu preset — the paper's BC (SPTA@32x demonstrations), GAIL and ILLC
# (the BC prior, then PPO against AIRL), and our closed-loop SPTA — evaluate them and the expert,
# random and image-only servo baselines on both unseen test splits, and print the tables.
#
# One seed is an anecdote: the 5-seed tables of docs/results.md come from bench/v2_results.sh
# (≈ 1 h a seed on 2 cores, evaluations included). MAIN_EPISODES / MAIN_EPISODES_LARGE: evaluation episodes per
# `test` / `test-large` scene (10 / 3 here, where Table II uses 50, so that the job fits in 40
# minutes from a fresh clone).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
source scripts/server.sh

out=${ECMSIM_OUT:-out}
seed=${ECMSIM_SEED:-0}        # the benchmark scenes
train_seed=${ILLC_SEED:-$seed}  # the training runs (torch, demonstrations, rollouts)
preset=${ILLC_PRESET:-cpu}
episodes=${MAIN_EPISODES:-10}
episodes_large=${MAIN_EPISODES_LARGE:-3}
source scripts/venv_background.sh
venv_start
cargo build --release -p ecmsim
venv_wait
bin=target/release/ecmsim
illc="$ECMSIM_VENV/bin/illc"

# (Re)generated when missing, of another seed, of an older format, or without its val split.
if ! grep -q '^format = 2$' "$out/benchmark/manifest.toml" 2>/dev/null \
  || ! grep -q '^val = ' "$out/benchmark/manifest.toml" \
  || [ "$(cat "$out/benchmark/.seed" 2>/dev/null)" != "$seed" ]; then
  rm -rf "$out/benchmark"
  "$bin" scenes generate --count 195 --test 15 --test-large 100 --val 20 --seed "$seed" --out "$out/benchmark"
  echo "$seed" > "$out/benchmark/.seed"
fi
echo "## Benchmark scenes (seed $seed)"
"$bin" scenes stats "$out/benchmark"

port=${ECMSIM_PORT:-7447}
endpoint="tcp/127.0.0.1:$port"
start_server "$out/benchmark" "$endpoint" "$out/serve.log" --renderer auto

runs="$out/runs"
train() {
  local algo=$1 run="$runs/$1-$preset-seed$train_seed"
  shift
  echo "## Training $algo (preset $preset, seed $train_seed) into $run"
  "$illc" train --algo "$algo" --preset "$preset" --seed "$train_seed" --server "$endpoint" --out "$run" "$@"
}
train bc
# The paper's ILLC starts from the BC prior: the BC run's own, so the two differ by the adversarial
# phase alone.
train illc --prior "$runs/bc-$preset-seed$train_seed/prior.pt"
train gail
train closed-loop
# One process for the 14 evaluations and the tables (scripts/main_eval.py).
"$ECMSIM_VENV/bin/python" scripts/main_eval.py "$runs" "$preset-seed$train_seed" "$endpoint" \
  "$episodes" "$episodes_large" "$preset"
