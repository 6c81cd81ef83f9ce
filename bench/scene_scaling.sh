#!/usr/bin/env bash
# Does behaviour cloning generalize with more training scenes? Trains BC (cpu preset) on N extra
# generated training scenes (seed 1, so none is a benchmark scene) and evaluates it on the
# benchmark's 15 unseen test scenes, keeping the demonstration count about that of the 80-scene
# benchmark (SPTA rate ≈ 33·80/N − 1). A diagnostic, not the benchmark: the benchmark stays 80/15.
#
#   bash bench/scene_scaling.sh 160 320     # one BC run per N into out/scaling/nN/bc-seedS; a table row each
#   ECMSIM_SEED=1 bash bench/scene_scaling.sh 640   # another training seed (the scenes stay the same)
#   SCALING_ARGS="--set bc.loss=nll" bash bench/scene_scaling.sh 80   # extra `illc train` arguments
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_prelude.sh
seed=${ECMSIM_SEED:-0}
port=${ECMSIM_PORT:-7451}
for n in "${@:-320}"; do
  root="$out/scaling/n$n"
  mkdir -p "$root/scenes"
  [ -f "$root/extra/manifest.toml" ] || "$bin" scenes generate --count "$n" --test 0 --seed 1 --out "$root/extra"
  "$ECMSIM_VENV/bin/python" - "$root" "$bench" <<'PY'
import os, sys, tomllib
from pathlib import Path
root, bench = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
extra = tomllib.loads((root / "extra" / "manifest.toml").read_text())["splits"]["train"]
test = tomllib.loads((bench / "manifest.toml").read_text())["splits"]["test"]
links = {f"x{s}": root / "extra" / s for s in extra} | {s: bench / s for s in test}
for name, target in links.items():
    link = root / "scenes" / name
    if not link.exists():
        link.symlink_to(target)
q = lambda names: "[" + ", ".join(f'"{n}"' for n in names) + "]"
train = [f"x{s}" for s in extra]
(root / "scenes" / "manifest.toml").write_text(
    f"format = 2\nscenes = {q(train + test)}\n\n[splits]\ntrain = {q(train)}\ntest = {q(test)}\n"
)
PY
  rate=$(( (33 * 80 + n / 2) / n - 1 ))
  start_server "$root/scenes" "tcp/127.0.0.1:$port" "$root/serve.log"
  run="$root/bc-seed$seed"
  rm -rf "$run"  # a fresh run: illc train would resume a finished one
  TQDM_DISABLE=1 "$ECMSIM_VENV/bin/illc" train --algo bc --preset cpu --seed "$seed" --spta-rate "$rate" \
    --server "tcp/127.0.0.1:$port" --out "$run" ${SCALING_ARGS:-} 2> "$run.train.log"
  "$ECMSIM_VENV/bin/illc" eval --run "$run" --split test --server "tcp/127.0.0.1:$port" > "$run.eval.txt"
  echo "| $n training scenes (SPTA@${rate}x), seed $seed | $(tail -1 "$run.eval.txt" | cut -d'|' -f3-)"
  stop_server
done
