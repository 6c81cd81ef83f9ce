#!/usr/bin/env bash
# Issue 14's round trip on a whole split: every scene of SPLIT (test) in SCENES (out/benchmark)
# rendered at 320×256 as a TUM RGB-D clip (clean, or with stereo noise with NOISE=1), or with
# STEREO=1 as a rectified stereo clip (NOISE=1: --image-noise) reconstructed with --stereo,
# reconstructed, and gathered into a scene set of the same names in OUT (out/recon-test); then
# the expert, the image-only servo and each trained run given in RUNS, evaluated there from the
# canonical starts, beside the same on the original scenes.
#
#   RUNS="out/v2-learning/illc-s0 out/v2-learning/illc-s1" bash bench/reconstructed_set.sh
#   STEREO=1 RUNS=out/v2/closed-loop-s0 bash bench/reconstructed_set.sh
#
# Prints one markdown row per method and set. EPISODES: per scene (50). RECON_ARGS: more
# `ecmsim reconstruct` arguments (`--view-agreement 0.65`).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
source scripts/setup_python.sh
source scripts/server.sh
cargo build --release -p ecmsim
bin=target/release/ecmsim
scenes=${SCENES:-out/benchmark}
split=${SPLIT:-test}
suffix=""
[ "${STEREO:-0}" != 1 ] || suffix=-stereo
[ "${NOISE:-0}" != 1 ] || suffix=$suffix-noisy
dst=${OUT:-out/recon-$split$suffix}
episodes=${EPISODES:-50}
names=$("$ECMSIM_VENV/bin/python" -c "import sys, tomllib; print(' '.join(tomllib.load(open(sys.argv[1], 'rb'))['splits'][sys.argv[2]]))" "$scenes/manifest.toml" "$split")
mkdir -p "$dst/clips"
for s in $names; do
  [ -f "$dst/$s/points.ply" ] && continue
  noise=()
  if [ "${STEREO:-0}" = 1 ]; then
    [ "${NOISE:-0}" = 1 ] && noise=(--image-noise)
    "$bin" render --scene "$scenes/$s" --trajectory --format stereo --width 320 --height 256 \
      --renderer cpu "${noise[@]}" --out "$dst/clips/$s" > /dev/null
    # shellcheck disable=SC2086
    "$bin" reconstruct --stereo "$dst/clips/$s" --out "$dst/$s" ${RECON_ARGS:-} 2>&1 | grep -v '^$' | tail -1
    continue
  fi
  [ "${NOISE:-0}" = 1 ] && noise=(--depth-noise)
  "$bin" render --scene "$scenes/$s" --trajectory --format tum-rgbd --width 320 --height 256 \
    --renderer cpu "${noise[@]}" --out "$dst/clips/$s" > /dev/null
  # shellcheck disable=SC2086
  "$bin" reconstruct --rgbd "$dst/clips/$s" --out "$dst/$s" ${RECON_ARGS:-} 2>&1 | grep -v '^$' | tail -1
done
{
  echo "format = 2"
  printf 'scenes = [%s]\n\n[splits]\n' "$(printf '"%s", ' $names | sed 's/, $//')"
  printf '%s = [%s]\n' "$split" "$(printf '"%s", ' $names | sed 's/, $//')"
} > "$dst/manifest.toml"
port=${ECMSIM_PORT:-7460}
endpoint="tcp/127.0.0.1:$port"
start_server "$dst" "$endpoint" "$dst/serve.log" --renderer cpu
illc="$ECMSIM_VENV/bin/illc"
echo "| method | set | SR (%) | a_eff (mm/step) | steps |"
echo "|---|---|---|---|---|"
row() { "$ECMSIM_VENV/bin/python" -c "
import json, sys
s = json.load(open(sys.argv[1]))['summary']
f = lambda k: s[k]['mean'] if s[k]['mean'] is not None else float('nan')
print(f'| {sys.argv[2]} | {sys.argv[3]} | {f(\"success_rate\"):.2f} | {f(\"action_efficiency\"):.2f} | {f(\"steps\"):.2f} |')" "$@"; }
"$illc" eval --baseline expert --split "$split" --episodes "$episodes" --server "$endpoint" --out "$dst/eval-expert" > /dev/null
row "$dst/eval-expert/eval.json" expert reconstructed
"$illc" eval --baseline servo --split "$split" --episodes "$episodes" --server "$endpoint" --out "$dst/eval-servo" > /dev/null
row "$dst/eval-servo/eval.json" servo reconstructed
for run in ${RUNS:-}; do
  slug=$(echo "$run" | tr '/' '_')
  "$illc" eval --run "$run" --split "$split" --episodes "$episodes" --server "$endpoint" --out "$dst/eval-$slug" > /dev/null
  for file in "" -prior; do
    name=$run
    [ -z "$file" ] || name="$run (prior)"
    if [ -f "$dst/eval-$slug/eval-$split$file/eval.json" ]; then
      row "$dst/eval-$slug/eval-$split$file/eval.json" "$name" reconstructed
    fi
    if [ -f "$run/eval-$split$file/eval.json" ]; then
      row "$run/eval-$split$file/eval.json" "$name" original
    fi
  done
done
