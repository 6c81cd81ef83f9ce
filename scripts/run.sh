#!/usr/bin/env bash
# The main job (README). For now: build, generate the synthetic benchmark, print its Table I,
# evaluate the expert policy on the test split, render an expert trajectory as pictures and
# measure render throughput. Training (ILLC) takes this place once the learner exists.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh

out=${ECMSIM_OUT:-out}
seed=${ECMSIM_SEED:-0}
cargo build --release -p ecmsim
bin=target/release/ecmsim

if [ ! -f "$out/benchmark/manifest.toml" ] || [ "$(cat "$out/benchmark/.seed" 2>/dev/null)" != "$seed" ]; then
  "$bin" scenes generate --count 95 --test 15 --seed "$seed" --out "$out/benchmark"
  echo "$seed" > "$out/benchmark/.seed"
fi
echo "## Benchmark scenes (seed $seed)"
"$bin" scenes stats "$out/benchmark"
"$bin" render --scene "$out/benchmark/scene-080" --trajectory --out "$out/pictures/scene-080" --renderer cpu
echo "## Expert policy on the test split (50 random starts per scene)"
"$bin" expert --scenes "$out/benchmark" --split test --episodes 50
echo "## Render throughput"
"$bin" bench render --scenes "$out/benchmark" --batch 1,16,64 --renderer cpu --seconds 2
