#!/usr/bin/env bash
# Whether the deployed policy averages its action with the mirrored view's (`eval.mirror_average`),
# chosen on `val` alone: every BC, ILLC and closed-loop SPTA run of a bench/v2_results.sh root is
# evaluated on `val` (50 episodes a scene) with the average and without, then summarized, each
# method's `off` paired by seed against its `on`. Evaluation only: the weights are the same
# either way (training acts with the network alone).
#
#   bash bench/v2_mirror_val.sh                                   # the runs of out/v2
#   V2_ROOT=out/v2-seed11 ECMSIM_SEED=11 bash bench/v2_mirror_val.sh
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_prelude.sh
root=${V2_ROOT:-$out/v2}
endpoint="tcp/127.0.0.1:${ECMSIM_PORT:-7455}"
start_server "$bench" "$endpoint" "$root/serve-${ECMSIM_PORT:-7455}.log" --renderer auto
rows=() compare=()
for algo in bc illc closed-loop; do
  on=() off=()
  for run in "$root/$algo"-s*/; do
    run=${run%/}
    [ -f "$run/policy.pt" ] || continue
    # `illc eval` names the folder of the mode the run's config does not say with a suffix: with
    # `eval` (on, the cpu preset's), eval-val is on and eval-val-nomirror off.
    grep -q '"mirror_average": "eval"' "$run/config.json" || {
      echo "v2_mirror_val: $run does not evaluate with eval.mirror_average = eval (a cpu-preset run)" >&2
      exit 1
    }
    for mode in on off; do
      dir="$run/eval-val"
      [ "$mode" = off ] && dir="$run/eval-val-nomirror"
      [ -f "$dir/eval.json" ] || "$illc" eval --run "$run" --split val --episodes 50 --no-prior \
        --mirror-average "$mode" --server "$endpoint" > /dev/null
      if [ "$mode" = on ]; then on+=("$dir"); else off+=("$dir"); fi
    done
  done
  [ ${#on[@]} -gt 0 ] || continue
  rows+=("$algo, mirror-averaged=$(join "${on[@]}")" "$algo, network alone=$(join "${off[@]}")")
  compare+=(--compare "$algo, network alone:$algo, mirror-averaged")
done
[ ${#rows[@]} -gt 0 ] || { echo "v2_mirror_val: no bc, illc or closed-loop run in $root" >&2; exit 1; }
"$illc" summarize "${rows[@]}" "${compare[@]}"
