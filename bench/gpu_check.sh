#!/usr/bin/env bash
# The device check for a machine with a real GPU (one prepared script, a few minutes): builds,
# generates a small scene set, runs the CPU/wgpu parity tests on the real adapter and times the
# wgpu backend at large batches next to the CPU backend. Results go to ${OUT:-out/gpu_check}.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-out/gpu_check}
mkdir -p "$out"
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
chmod 700 "$XDG_RUNTIME_DIR"
cargo build --release -p ecmsim 2>&1 | tail -1
bin=target/release/ecmsim
"$bin" scenes generate --count 8 --test 2 --seed 0 --out "$out/scenes"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv > "$out/gpu.txt" 2>&1 || true
cargo test --release -p ecmsim --test gpu_parity 2>&1 | tee "$out/parity.txt" | tail -3
"$bin" bench render --scenes "$out/scenes" --renderer wgpu --batch 64,256,1024,4096 --seconds 3 --json > "$out/wgpu.json"
"$bin" bench render --scenes "$out/scenes" --renderer cpu --batch 64 --seconds 3 --json > "$out/cpu.json"
cat "$out/gpu.txt" "$out/wgpu.json" "$out/cpu.json"
