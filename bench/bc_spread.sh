#!/usr/bin/env bash
# Which part of a training seed makes BC's seed-to-seed spread (docs/results.md, "where BC's seed
# spread comes from"). A seed sets the SPTA paths (`seed`), the 8 held-out training scenes
# (`val_seed`) and torch's stream: initialization, minibatch order, augmentation (`init_seed`).
# One BC run of the cpu preset per SEED:INIT_SEED:VAL_SEED triple, each evaluated on `test` (50
# episodes a scene) and `test-large` (20), then one table of them all.
#
#   SPREAD_RUNS="0:1:0 1:0:1 0:0:1 1:1:0" bash bench/bc_spread.sh
#
# SPREAD_ROOT: the folder of the runs `bc-sS-iI-vV` (out/v2-split); a triple with all three equal is
# the preset's own seed. Two invocations with different ECMSIM_PORT and OMP_NUM_THREADS=1 share two
# cores.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_prelude.sh
root=${SPREAD_ROOT:-$out/v2-split}
mkdir -p "$root"
port=${ECMSIM_PORT:-7466}
endpoint="tcp/127.0.0.1:$port"
start_server "$bench" "$endpoint" "$root/serve-$port.log" --renderer auto
for triple in ${SPREAD_RUNS:?give SPREAD_RUNS="SEED:INIT_SEED:VAL_SEED ..."}; do
  IFS=: read -r s i v <<< "$triple"
  run="$root/bc-s$s-i$i-v$v"
  [ -f "$run/policy.pt" ] || "$illc" train --algo bc --preset cpu --seed "$s" --set init_seed="$i" \
    --set val_seed="$v" --server "$endpoint" --out "$run" 2> "$run.log"
  for split in test test-large; do
    episodes=50
    [ "$split" = test-large ] && episodes=20
    [ -f "$run/eval-$split/eval.json" ] || "$illc" eval --run "$run" --split "$split" --episodes "$episodes" \
      --server "$endpoint" > /dev/null 2>> "$run.log"
  done
done
"$ECMSIM_VENV/bin/python" - "$root" <<'PY'
import csv, json, sys
from pathlib import Path

print("| SPTA paths (seed) | held-out scenes (val_seed) | torch (init_seed) | test-large SR | test SR | last-epoch action MSE |")
print("|---|---|---|---|---|---|")
for run in sorted(Path(sys.argv[1]).glob("bc-s*-i*-v*/")):
    s, i, v = (part[1:] for part in run.name.split("-")[1:])
    sr = {}
    for split in ("test-large", "test"):
        f = run / f"eval-{split}" / "eval.json"
        sr[split] = f"{json.loads(f.read_text())['summary']['success_rate']['mean']:.2f}" if f.exists() else "–"
    mse = list(csv.DictReader(open(run / "bc_log.csv")))[-1]["mse"] if (run / "bc_log.csv").exists() else "nan"
    print(f"| {s} | {v} | {i} | {sr['test-large']} | {sr['test']} | {float(mse):.4f} |")
PY
