#!/usr/bin/env bash
# Sourced by the bench scripts that train or evaluate on the benchmark, from the repository root:
# the environment (setup.sh, setup_python.sh, server.sh), the release build, and `bin`, `illc`,
# `out` and `bench`, the v2 benchmark of seed ECMSIM_SEED (0 by default; another seed in a folder
# of its own), generated when it is missing, of an older format or without its `val` split.
source scripts/setup.sh
source scripts/setup_python.sh
source scripts/server.sh
cargo build --release -p ecmsim
bin=target/release/ecmsim
illc="$ECMSIM_VENV/bin/illc"
out=${ECMSIM_OUT:-out}
bench_seed=${ECMSIM_SEED:-0}
bench="$out/benchmark"
[ "$bench_seed" = 0 ] || bench="$out/benchmark-seed$bench_seed"
if ! grep -q '^format = 2$' "$bench/manifest.toml" 2>/dev/null || ! grep -q '^val = ' "$bench/manifest.toml"; then
  rm -rf "$bench"
  "$bin" scenes generate --count 195 --test 15 --test-large 100 --val 20 --seed "$bench_seed" --out "$bench"
fi
# `join A B …`: the arguments joined by commas (the lists `illc summarize NAME=DIR,DIR` takes).
join() { local IFS=,; echo "$*"; }
# `eval_val RUN [WEIGHTS]`: RUN's policy (or its snapshot WEIGHTS, policy_roundK.pt) on `val`, 50
# episodes a scene, into RUN/eval-val[-policy_roundK] unless that is done; prints the folder. The
# caller sets `endpoint`; eval's messages go to RUN.log.
eval_val() {
  local weights=${2:-policy.pt} suffix=""
  [ "$weights" = policy.pt ] || suffix="-${weights%.pt}"
  [ -f "$1/eval-val$suffix/eval.json" ] || "$illc" eval --run "$1" --weights "$weights" --split val --episodes 50 \
    --no-prior --server "$endpoint" > /dev/null 2>> "$1.log" || return 1
  echo "$1/eval-val$suffix"
}
