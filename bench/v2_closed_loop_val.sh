#!/usr/bin/env bash
# A closed-loop SPTA variant against the cpu preset's, chosen on `val` alone: for each training
# seed, `illc train --algo closed-loop --preset cpu` with the variant's arguments, evaluated on
# `val` (50 episodes a scene), then summarized, paired by seed against the preset's closed-loop
# runs of the same root (bench/v2_results.sh's closed-loop-sS, evaluated on `val` here if they
# are not yet).
#
#   CL_NAME=wide16 CL_ARGS="--set rounds.count=16 --set rollout.num_envs=64 --set rounds.average_last=4" \
#     bash bench/v2_closed_loop_val.sh
#
# CL_NAME: the variant's runs are closed-loop-CL_NAME-sS; CL_ARGS: its `illc train` arguments (with
# `--set rounds.snapshots=[K,…]`, each snapshot is evaluated too and gets a row "NAME, K rounds");
# CL_SEEDS: training seeds (1 2 3 4: seed 0 of out/v2 is the main job's run); V2_ROOT (out/v2),
# ECMSIM_SEED, ECMSIM_OUT: as bench/v2_results.sh. It reads `val` and nothing else.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_prelude.sh
root=${V2_ROOT:-$out/v2}
name=${CL_NAME:?set CL_NAME: the name of the variant}
[ -n "${CL_ARGS:-}" ] || { echo "v2_closed_loop_val: CL_ARGS is empty: the variant would be the preset" >&2; exit 2; }
endpoint="tcp/127.0.0.1:${ECMSIM_PORT:-7454}"
start_server "$bench" "$endpoint" "$root/serve-${ECMSIM_PORT:-7454}.log" --renderer auto
preset=() variant=()
declare -A snapshots=()
for s in ${CL_SEEDS:-1 2 3 4}; do
  base="$root/closed-loop-s$s" run="$root/closed-loop-$name-s$s"
  [ -f "$base/policy.pt" ] || { echo "v2_closed_loop_val: $base has no policy.pt (run bench/v2_results.sh)" >&2; exit 1; }
  # shellcheck disable=SC2086
  [ -f "$run/policy.pt" ] || "$illc" train --algo closed-loop --preset cpu --seed "$s" --server "$endpoint" \
    --out "$run" $CL_ARGS 2> "$run.log"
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
"$illc" summarize "Closed-loop SPTA (cpu preset)=$(join "${preset[@]}")" "${rows[@]}" "$name=$(join "${variant[@]}")" \
  --compare "$name:Closed-loop SPTA (cpu preset)"
