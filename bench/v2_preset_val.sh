#!/usr/bin/env bash
# A preset field (or a few) against the cpu preset's value, chosen on `val` alone (docs/decisions.md,
# "Preset fields"): for each training seed, the preset's run of one method and the variant's, both
# evaluated on `val` (50 episodes a scene), then summarized, the variant paired by seed against
# the preset (rliable: 95 % CI over seeds, then scenes). It reads `val` and nothing else.
#
#   VAL_ALGO=bc VAL_NAME=nogoal VAL_ARGS="--set bc.goal_coef=0" bash bench/v2_preset_val.sh
#   VAL_ALGO=illc VAL_NAME=nobc VAL_ARGS="--set adversarial.bc_coef=0" V2_ROOT=out/v2-table3/illc \
#     bash bench/v2_preset_val.sh
#
# The preset's runs are V2_ROOT/ALGO-sS, as bench/v2_results.sh trains them (and trained here,
# the same way, when the root lacks them, so that the two scripts share them); the variant's are
# V2_ROOT/ALGO-VAL_NAME-sS. An ILLC variant starts from the preset's BC prior of its seed
# (bc-sS/prior.pt), so the pair differs by the adversarial phase's fields alone. With `--set
# rounds.snapshots=[K,…]` in VAL_ARGS, each closed-loop snapshot gets a row "NAME, K rounds".
#
# VAL_ALGO: bc, gail, illc or closed-loop; VAL_NAME: the variant's name; VAL_ARGS: its `illc
# train` arguments; VAL_SEEDS: training seeds (0 1 2); V2_ROOT (out/v2), ECMSIM_SEED, ECMSIM_OUT,
# ECMSIM_PORT (7454): as bench/v2_results.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_prelude.sh
root=${V2_ROOT:-$out/v2}
algo=${VAL_ALGO:?set VAL_ALGO: bc, gail, illc or closed-loop}
name=${VAL_NAME:?set VAL_NAME: the name of the variant}
case $algo in bc | gail | illc | closed-loop) ;; *)
  echo "v2_preset_val: unknown VAL_ALGO $algo (have: bc gail illc closed-loop)" >&2; exit 2 ;;
esac
[ -n "${VAL_ARGS:-}" ] || { echo "v2_preset_val: VAL_ARGS is empty: the variant would be the preset" >&2; exit 2; }
mkdir -p "$root"
endpoint="tcp/127.0.0.1:${ECMSIM_PORT:-7454}"
start_server "$bench" "$endpoint" "$root/serve-${ECMSIM_PORT:-7454}.log" --renderer auto
# `train RUN ALGO SEED ARGS…`: RUN trained unless it holds a policy (an interrupted run resumes).
train() {
  local run=$1 a=$2 s=$3
  shift 3
  [ -f "$run/policy.pt" ] || "$illc" train --algo "$a" --preset cpu --seed "$s" --server "$endpoint" \
    --out "$run" "$@" 2> "$run.log"
}
preset=() variant=()
declare -A snapshots=()
for s in ${VAL_SEEDS:-0 1 2}; do
  base="$root/$algo-s$s" run="$root/$algo-$name-s$s" prior=()
  if [ "$algo" = illc ]; then
    train "$root/bc-s$s" bc "$s"
    prior=(--prior "$root/bc-s$s/prior.pt")
  fi
  train "$base" "$algo" "$s" "${prior[@]}"
  # shellcheck disable=SC2086
  train "$run" "$algo" "$s" "${prior[@]}" $VAL_ARGS
  preset+=("$(eval_val "$base")") variant+=("$(eval_val "$run")")
  for w in "$run"/policy_round*.pt; do
    [ -f "$w" ] || continue
    w=$(basename "$w")
    k=${w#policy_round} k=${k%.pt}
    snapshots[$k]="${snapshots[$k]:+${snapshots[$k]},}$(eval_val "$run" "$w")"
  done
done
rows=()
for k in $(printf '%s\n' "${!snapshots[@]}" | sort -n); do rows+=("$name, $k rounds=${snapshots[$k]}"); done
"$illc" summarize "$algo (cpu preset)=$(join "${preset[@]}")" "${rows[@]}" "$name=$(join "${variant[@]}")" \
  --compare "$name:$algo (cpu preset)"
