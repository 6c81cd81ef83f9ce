#!/usr/bin/env bash
# How many closed-loop rounds, chosen on `val` alone: the closed-loop runs of a bench/v2_results.sh
# root trained with `V2_TRAIN_ARGS="--set rounds.snapshots=[16,24]"` keep, beside their 32 rounds,
# the weights runs of 16 and 24 rounds would keep (the mean of their last `rounds.average_last`
# rounds: no round depends on how many follow it). Each is evaluated on `val` (50 episodes a
# scene), then summarized, 24 and 16 paired by seed against 32.
#
#   bash bench/v2_rounds_val.sh                     # the closed-loop runs of out/v2
#   V2_ROOT=out/v2-seed11 ECMSIM_SEED=11 bash bench/v2_rounds_val.sh
#
# Runs without the snapshots (seed 0 of out/v2 comes from the main job) are left out.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_prelude.sh
root=${V2_ROOT:-$out/v2}
endpoint="tcp/127.0.0.1:${ECMSIM_PORT:-7453}"
start_server "$bench" "$endpoint" "$root/serve-${ECMSIM_PORT:-7453}.log" --renderer auto
declare -A found=()
for run in "$root"/closed-loop-s*/; do
  run=${run%/}
  [ -f "$run/policy_round16.pt" ] && [ -f "$run/policy_round24.pt" ] || continue
  for w in policy_round16.pt policy_round24.pt policy.pt; do
    found[$w]="${found[$w]:+${found[$w]},}$(eval_val "$run" "$w")"
  done
done
if [ ${#found[@]} -eq 0 ]; then
  echo "v2_rounds_val: no closed-loop run in $root has the round-16 and round-24 snapshots" >&2
  exit 1
fi
"$illc" summarize "16 rounds=${found[policy_round16.pt]}" "24 rounds=${found[policy_round24.pt]}" \
  "32 rounds=${found[policy.pt]}" --compare "24 rounds:32 rounds" --compare "16 rounds:32 rounds"
