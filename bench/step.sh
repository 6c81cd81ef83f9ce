#!/usr/bin/env bash
# Server step benchmark over Zenoh on loopback (issue 4): every configuration in one run, so the
# ratios compare like with like on a machine whose speed drifts.
# Usage: bash bench/step.sh SCENES_DIR [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
scenes=${1:?scene set folder}
secs=${2:-6}
bin=target/release/ecmsim
cargo build --release -q -p ecmsim
run() { "$bin" bench step --scenes "$scenes" --port 7463 --seconds "$secs" "$@" 2>/dev/null | sed "s/^/[$*] /"; }
run --envs 64                           # same host, shared memory (default)
run --envs 64 --shm-pool-mib 0          # TCP only (as for a remote client)
run --envs 64 --depth uint16            # compact depth, shared memory
run --envs 64 --depth uint16 --shm-pool-mib 0
run --envs 16 --clients 4               # 4 clients x 16 envs vs 1 client x 64 envs
