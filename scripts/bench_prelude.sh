#!/usr/bin/env bash
# Sourced by the bench scripts that train or evaluate on the benchmark, from the repository root:
# the environment (setup.sh, setup_python.sh, server.sh), the release build, and `bin`, `illc`,
# `out` and `bench`, the v2 benchmark (generated when it is missing or of an older format).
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
