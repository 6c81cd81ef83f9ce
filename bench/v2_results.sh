#!/usr/bin/env bash
# Table II of docs/results.md: expert, random and the image-only servo once, then for each training
# seed the paper's BC, GAIL and ILLC and our closed-loop SPTA with the cpu preset, all evaluated
# from the same canonical starts, then mean ± std across seeds per split with `illc summarize`,
# each method paired by seed against BC (rliable: 95 % CI over seeds, then scenes).
#
#   bash bench/v2_results.sh                                        # seeds 0–4, test and test-large
#   ECMSIM_SEED=11 V2_ROOT=out/v2-seed11 bash bench/v2_results.sh   # the confirmation benchmark seed
#   V2_SPLITS=val V2_ROOT=out/v2-val bash bench/v2_results.sh       # choosing: `val` and nothing else
#
# Selection discipline (docs/decisions.md): a choice reads `val` alone (V2_SPLITS=val); `test` and
# `test-large` are read once, for the table, never to adopt anything.
#
# ILLC starts from the BC run of its seed (`illc train --prior bc-sS/prior.pt`): the paper's BC
# prior is the BC baseline, so the pair differs by the adversarial phase alone. V2_ROOT: runs and
# baselines (out/v2); V2_SEEDS (0 1 2 3 4); V2_ALGOS (bc gail illc closed-loop; illc needs bc);
# V2_SPLITS (test test-large); V2_JOBS: runs trained at once (1; with more, set OMP_NUM_THREADS=1:
# two jobs of two torch threads each on two cores ran 3.4 times slower than one); V2_TRAIN_ARGS:
# extra `illc train` arguments; V2_EPISODES_LARGE: episodes per test-large scene (50);
# V2_ILLC_PRIOR: `bc` (the bc run's prior) or `own` (ILLC trains its own, e.g. with bc.epochs=0:
# Table III's w/o prior); V2_EVAL_ALGOS: the methods evaluated on the splits (V2_ALGOS; Table III
# evaluates only ILLC, whose BC is its prior); ECMSIM_SEED: the benchmark's seed (bench_prelude.sh).
#
# Every finished evaluation is also kept in results/ROOTNAME (bench/v2_archive.sh), and restored
# from there first: a run evaluated on every split is not trained again, so the job resumes on a
# machine that has lost its run folders (committed, the archive is what the tables cite).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_prelude.sh
root=${V2_ROOT:-$out/v2}
mkdir -p "$root"
endpoint="tcp/127.0.0.1:${ECMSIM_PORT:-7452}"
start_server "$bench" "$endpoint" "$root/serve-${ECMSIM_PORT:-7452}.log" --renderer auto
read -r -a splits <<< "${V2_SPLITS:-test test-large}"
algos=${V2_ALGOS:-bc gail illc closed-loop}
eval_algos=${V2_EVAL_ALGOS:-$algos}
bash bench/v2_archive.sh restore "$root"
# `evaluated RUN`: RUN has an evaluation on every split.
evaluated() {
  local split
  for split in "${splits[@]}"; do [ -f "$1/eval-$split/eval.json" ] || return 1; done
}
for split in "${splits[@]}"; do
  for baseline in expert random servo; do
    [ -f "$root/$baseline-$split/eval.json" ] || "$illc" eval --baseline "$baseline" --split "$split" \
      --server "$endpoint" --out "$root/$baseline-$split" > /dev/null
  done
done
bash bench/v2_archive.sh save "$root"
train_and_eval() {
  local algo=$1 s=$2 run="$root/$1-s$2" prior=()
  # ILLC's prior is the BC baseline's: trained once, by the bc job of the same seed.
  [ "$algo" = illc ] && [ "${V2_ILLC_PRIOR:-bc}" = bc ] && prior=(--prior "$root/bc-s$s/prior.pt")
  # A BC run kept only as ILLC's prior is not needed once that ILLC is evaluated.
  [ "$algo" = bc ] && [[ " $eval_algos " != *" bc "* ]] && evaluated "$root/illc-s$s" && return 0
  local train=1
  [ -f "$run/policy.pt" ] && train=0
  if evaluated "$run"; then
    train=0
    # A BC run restored from the archive is trained again while its ILLC still needs its prior.
    [ "$algo" = bc ] && [[ " $algos " == *" illc "* ]] && ! evaluated "$root/illc-s$s" \
      && [ ! -f "$run/prior.pt" ] && train=1
  fi
  # shellcheck disable=SC2086
  [ "$train" = 0 ] || "$illc" train --algo "$algo" --preset cpu --seed "$s" --server "$endpoint" \
    --out "$run" "${prior[@]}" ${V2_TRAIN_ARGS:-} 2> "$run.log"
  [[ " $eval_algos " == *" $algo "* ]] || return 0
  for split in "${splits[@]}"; do
    local episodes=50
    [ "$split" = test-large ] && episodes=${V2_EPISODES_LARGE:-50}
    [ -f "$run/eval-$split/eval.json" ] || "$illc" eval --run "$run" --split "$split" --episodes "$episodes" \
      --no-prior --server "$endpoint" > /dev/null 2>> "$run.log"
  done
  bash bench/v2_archive.sh save "$root" 2>> "$run.log"
}
# Only the training jobs are waited for (a bare `wait` would wait for the server too). A job that
# fails (killed for memory, say) does not stop the others, whose runs share this script's server:
# the script goes on, summarizes what finished, and exits 1 at the end. ILLC waits for its BC.
pids=()
failed=0
launch() {
  train_and_eval "$@" &
  pids+=("$!")
  if [ "${#pids[@]}" -ge "${V2_JOBS:-1}" ]; then
    wait -n "${pids[@]}" || failed=1
    local running=() p
    for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && running+=("$p"); done
    pids=("${running[@]}")
  fi
}
for s in ${V2_SEEDS:-0 1 2 3 4}; do
  for algo in $algos; do
    if [ "$algo" = illc ] && [ "${V2_ILLC_PRIOR:-bc}" = bc ]; then
      # Its prior first: wait for the jobs in flight (the bc job of this seed among them).
      for p in "${pids[@]}"; do wait "$p" || failed=1; done
      pids=()
      if ! evaluated "$root/illc-s$s" && [ ! -f "$root/bc-s$s/prior.pt" ]; then
        echo "v2_results: no BC prior for seed $s" >&2
        failed=1
        continue
      fi
    fi
    launch "$algo" "$s"
  done
done
for p in "${pids[@]}"; do wait "$p" || failed=1; done
# `row NAME ALGO`: a row NAME of the runs ALGO-s* that have an evaluation on this split.
row() {
  local d found=()
  for d in "$root/$2"-s*/; do [ -d "${d}eval-$split" ] && found+=("${d}eval-$split"); done
  [ ${#found[@]} -gt 0 ] && rows+=("$1=$(join "${found[@]}")") && have[$1]=1
  return 0
}
for split in "${splits[@]}"; do
  echo "### $split"
  rows=() compare=()
  declare -A have=()
  row BC bc
  row GAIL gail
  row ILLC illc
  row "Closed-loop SPTA (ours)" closed-loop
  if [ -n "${have[BC]:-}" ]; then
    for name in GAIL ILLC "Closed-loop SPTA (ours)"; do
      [ -n "${have[$name]:-}" ] && compare+=(--compare "$name:BC")
    done
  fi
  "$illc" summarize "Expert=$root/expert-$split" "Random=$root/random-$split" \
    "Image-only servo=$root/servo-$split" "${rows[@]}" "${compare[@]}"
  unset have
done
if [ "$failed" -ne 0 ]; then
  echo "v2_results: a training or evaluation job failed; see the run logs in $root" >&2
  exit 1
fi
