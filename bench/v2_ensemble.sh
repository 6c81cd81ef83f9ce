#!/usr/bin/env bash
# Closed-loop SPTA ×K (illc/ensemble.py): K closed-loop runs of other training seeds acting with the
# mean of their actions, against one closed-loop run, paired. Ensemble i is made of seeds
# i, i + n, …, i + (K−1)·n, where n is the number of ensembles; it is paired with the single run
# of seed i, one of its members, so that each pair differs by the K − 1 members added.
#
#   bash bench/v2_ensemble.sh                                   # K = 3, ensembles 0–4, on `val`
#   ENS_SPLITS="test test-large" ENS_SINGLE=out/v2-table3/illc bash bench/v2_ensemble.sh  # a table
#
# ENS_ROOT (out/v2-ensemble): the member runs (closed-loop-sS) and ensembles (closed-loop-xK-sI);
# ENS_SINGLE: a bench/v2_results.sh root whose closed-loop-sS runs are linked in rather than trained
# again (its Table II runs); ENS_K (3); ENS_SEEDS (0 1 2 3 4: the ensembles, and the single runs
# they are paired with); ENS_SPLITS (val: choosing reads `val` alone; `test` and `test-large` only
# for a table, once); V2_EPISODES_LARGE (50): episodes per test-large scene, 50 on the others.
# ECMSIM_SEED, ECMSIM_OUT, ECMSIM_PORT (7456): as bench/v2_results.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_prelude.sh
root=${ENS_ROOT:-$out/v2-ensemble}
k=${ENS_K:-3}
read -r -a seeds <<< "${ENS_SEEDS:-0 1 2 3 4}"
read -r -a splits <<< "${ENS_SPLITS:-val}"
n=${#seeds[@]}
[ "$k" -ge 2 ] || { echo "v2_ensemble: ENS_K=$k: an ensemble needs at least 2 members" >&2; exit 2; }
mkdir -p "$root"
endpoint="tcp/127.0.0.1:${ECMSIM_PORT:-7456}"
start_server "$bench" "$endpoint" "$root/serve-${ECMSIM_PORT:-7456}.log" --renderer auto
# `member S`: the closed-loop run of seed S, linked from ENS_SINGLE or trained here; prints it.
member() {
  local run="$root/closed-loop-s$1"
  if [ ! -e "$run" ] && [ -n "${ENS_SINGLE:-}" ] && [ -f "$ENS_SINGLE/closed-loop-s$1/policy.pt" ]; then
    ln -s "$(realpath "$ENS_SINGLE/closed-loop-s$1")" "$run"
  fi
  [ -f "$run/policy.pt" ] || "$illc" train --algo closed-loop --preset cpu --seed "$1" --server "$endpoint" \
    --out "$run" 2> "$run.log" >&2
  echo "$run"
}
# `evaluate RUN [val]`: RUN on every split (once; with `val`, on `val` alone if it is one of them),
# 50 episodes a scene (V2_EPISODES_LARGE on test-large).
evaluate() {
  local split episodes
  for split in "${splits[@]}"; do
    [ "${2:-}" = val ] && [ "$split" != val ] && continue
    episodes=50
    [ "$split" = test-large ] && episodes=${V2_EPISODES_LARGE:-50}
    [ -f "$1/eval-$split/eval.json" ] || "$illc" eval --run "$1" --split "$split" --episodes "$episodes" \
      --no-prior --server "$endpoint" > /dev/null 2>> "$1.log"
  done
}
for i in "${!seeds[@]}"; do
  s=${seeds[$i]} members=()
  for j in $(seq 0 $((k - 1))); do members+=("$(member $((s + j * n)))"); done
  ens="$root/closed-loop-x$k-s$s"
  [ -f "$ens/policy.pt" ] || "$illc" ensemble --out "$ens" "${members[@]}"
  # Every member alone too, on `val`: the pair reads seed i's run, the members' mean says what
  # averaging adds. A table reads the test splits for the pair alone.
  evaluate "${members[0]}"
  for m in "${members[@]:1}"; do evaluate "$m" val; done
  evaluate "$ens"
  # The evaluations kept in results/ROOTNAME (bench/v2_archive.sh), as the table scripts keep theirs.
  bash bench/v2_archive.sh save "$root"
done
for split in "${splits[@]}"; do
  echo "### $split"
  single=() ensembles=()
  for s in "${seeds[@]}"; do
    single+=("$root/closed-loop-s$s/eval-$split") ensembles+=("$root/closed-loop-x$k-s$s/eval-$split")
  done
  "$illc" summarize "Closed-loop SPTA=$(join "${single[@]}")" "Closed-loop SPTA ×$k=$(join "${ensembles[@]}")" \
    --compare "Closed-loop SPTA ×$k:Closed-loop SPTA"
done
