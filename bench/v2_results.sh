#!/usr/bin/env bash
# The v2 results tables of docs/results.md: expert, random and the image-only servo once, then
# ILLC (with its BC prior) and GAIL with the cpu preset for each training seed, all evaluated on
# `test` and `test-large` (the same canonical starts for every method), then mean ± std across
# seeds per split with `illc summarize`.
#
#   bash bench/v2_results.sh            # seeds 0 1 2 into out/v2/
#   V2_SEEDS="3 4" bash bench/v2_results.sh
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
source scripts/setup_python.sh
source scripts/server.sh
cargo build --release -p ecmsim
bin=target/release/ecmsim
illc="$ECMSIM_VENV/bin/illc"
out=${ECMSIM_OUT:-out}
bench="$out/benchmark"
grep -q '^format = 2$' "$bench/manifest.toml" 2>/dev/null \
  || "$bin" scenes generate --count 195 --test 15 --test-large 100 --seed 0 --out "$bench"
root="$out/v2"
mkdir -p "$root"
endpoint="tcp/127.0.0.1:${ECMSIM_PORT:-7452}"
start_server "$bench" "$endpoint" "$root/serve.log" --renderer auto
splits=(test test-large)
for split in "${splits[@]}"; do
  for baseline in expert random servo; do
    [ -f "$root/$baseline-$split/eval.json" ] || "$illc" eval --baseline "$baseline" --split "$split" \
      --server "$endpoint" --out "$root/$baseline-$split" > /dev/null
  done
done
for s in ${V2_SEEDS:-0 1 2}; do
  for algo in illc gail; do
    run="$root/$algo-s$s"
    [ -f "$run/policy.pt" ] || "$illc" train --algo "$algo" --preset cpu --seed "$s" --server "$endpoint" --out "$run"
    for split in "${splits[@]}"; do
      [ -f "$run/eval-$split/eval.json" ] || "$illc" eval --run "$run" --split "$split" --server "$endpoint" > /dev/null
    done
  done
done
for split in "${splits[@]}"; do
  echo "### $split"
  join() { local IFS=,; echo "$*"; }
  illc_runs=() prior_runs=() gail_runs=()
  for d in "$root"/illc-s*/; do illc_runs+=("${d}eval-$split"); prior_runs+=("${d}eval-$split-prior"); done
  for d in "$root"/gail-s*/; do gail_runs+=("${d}eval-$split"); done
  "$illc" summarize "Expert=$root/expert-$split" "Random=$root/random-$split" \
    "Image-only servo=$root/servo-$split" "BC (the ILLC prior)=$(join "${prior_runs[@]}")" \
    "GAIL=$(join "${gail_runs[@]}")" "ILLC=$(join "${illc_runs[@]}")"
done
