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
# A short paper-preset training run (160x128, the paper's network), when the Python environment
# came along (.venv, carried or installed): proves the preset runs end to end on this machine.
if [ -x .venv/bin/illc ]; then
  source scripts/server.sh
  ECMSIM_VENV=.venv
  start_server "$out/scenes" "tcp/127.0.0.1:7499" "$out/serve.log" --renderer auto
  time .venv/bin/illc train --algo illc --preset paper --seed 0 --server tcp/127.0.0.1:7499 \
    --out "$out/paper-run" --bc-epochs 1 --iterations 3 --max-minutes 3 2> "$out/paper-train.txt" || true
  .venv/bin/illc eval --run "$out/paper-run" --split test --episodes 2 --server tcp/127.0.0.1:7499 \
    > "$out/paper-eval.txt" 2>&1 || true
  stop_server
  tail -5 "$out/paper-train.txt" "$out/paper-eval.txt"
fi
