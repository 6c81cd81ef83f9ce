#!/usr/bin/env bash
# The v2 results tables of docs/results.md: expert, random and the image-only servo once, then
# BC, ILLC (with its priors) and GAIL with the cpu preset for each training seed, all evaluated on
# `test` and `test-large` (the same canonical starts for every method), then mean ± std across
# seeds per split with `illc summarize`.
#
#   bash bench/v2_results.sh            # seeds 0 1 2 into out/v2/
#   V2_SEEDS="3 4" bash bench/v2_results.sh
#   V2_ROOT=out/v2-learning V2_SEEDS="0 1 2 3 4" V2_ALGOS=illc V2_JOBS=2 bash bench/v2_results.sh
#
# V2_ROOT: the folder of runs and baselines (out/v2); V2_ALGOS: what to train per seed ("bc illc
# gail"); V2_JOBS: seeds trained at once (1; training is bounded by iterations, not wall time,
# unless a run hits the preset's max_minutes, so sharing the cores changes times, not results);
# V2_ALGOS may hold `bc` (BC alone, runs `bc-sS`, summarized as "BC") and `dagger` (closed-loop
# SPTA from the prior, "DAgger (closed-loop SPTA)"). V2_TRAIN_ARGS: extra `illc train` arguments (e.g. "--set bc_coef=10"); V2_EPISODES_LARGE:
# evaluation episodes per `test-large` scene (50); V2_WEIGHTS: which of each run's weights to
# evaluate ("policy.pt"; e.g. "prior_ema.pt prior_swa.pt", the BC weight averages, summarized as
# "BC (prior_ema)" and so on); V2_PRIOR: start every run from an existing BC prior, `{seed}` standing
# for the seed (e.g. "out/v2-avg/bc-s{seed}/prior.pt": `illc train --prior`, the adversarial phase
# alone, and no evaluation of the prior; GAIL is then paired with the BC row by seed). With V2_JOBS > 1 set OMP_NUM_THREADS=1: two
# jobs of two torch threads each on two cores ran 3.4 times slower than one.
# The summary pairs ILLC with its prior by seed (`--compare`: 95 % CI over seeds, then scenes).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench_prelude.sh
root=${V2_ROOT:-$out/v2}
mkdir -p "$root"
endpoint="tcp/127.0.0.1:${ECMSIM_PORT:-7452}"
start_server "$bench" "$endpoint" "$root/serve-${ECMSIM_PORT:-7452}.log" --renderer auto
splits=(test test-large)
for split in "${splits[@]}"; do
  for baseline in expert random servo; do
    [ -f "$root/$baseline-$split/eval.json" ] || "$illc" eval --baseline "$baseline" --split "$split" \
      --server "$endpoint" --out "$root/$baseline-$split" > /dev/null
  done
done
train_and_eval() {
  local algo=$1 s=$2 run="$root/$1-s$2" prior=()
  [ -n "${V2_PRIOR:-}" ] && prior=(--prior "${V2_PRIOR//\{seed\}/$s}" --no-prior)
  # shellcheck disable=SC2086
  [ -f "$run/policy.pt" ] || "$illc" train --algo "$algo" --preset cpu --seed "$s" --server "$endpoint" \
    --out "$run" "${prior[@]:0:2}" ${V2_TRAIN_ARGS:-} 2> "$run.log"
  for split in "${splits[@]}"; do
    local episodes=50 w suffix
    [ "$split" = test-large ] && episodes=${V2_EPISODES_LARGE:-50}
    for w in ${V2_WEIGHTS:-policy.pt}; do
      suffix=""
      [ "$w" = policy.pt ] || suffix="-${w%.pt}"
      [ -f "$run/eval-$split$suffix/eval.json" ] || "$illc" eval --run "$run" --split "$split" \
        --episodes "$episodes" --weights "$w" --server "$endpoint" "${prior[@]:2}" > /dev/null 2>> "$run.log"
    done
  done
}
# Only the training jobs are waited for (a bare `wait` would wait for the server too). A job that
# fails (killed for memory, say) does not stop the others, whose runs share this script's server:
# the script goes on, summarizes what finished, and exits 1 at the end.
pids=()
failed=0
for s in ${V2_SEEDS:-0 1 2}; do
  for algo in ${V2_ALGOS:-bc illc gail}; do
    train_and_eval "$algo" "$s" &
    pids+=("$!")
    if [ "${#pids[@]}" -ge "${V2_JOBS:-1}" ]; then
      wait -n "${pids[@]}" || failed=1
      running=()
      for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && running+=("$p"); done
      pids=("${running[@]}")
    fi
  done
done
for p in "${pids[@]}"; do wait "$p" || failed=1; done
join() { local IFS=,; echo "$*"; }
# `row NAME ALGO SUFFIX`: a row NAME of the runs ALGO-s* that have an evaluation
# eval-SPLIT-SUFFIX (runs without one, such as priors given by V2_PRIOR, are left out).
row() {
  local d found=()
  for d in "$root/$2"-s*/; do [ -d "${d}eval-$split$3" ] && found+=("${d}eval-$split$3"); done
  [ ${#found[@]} -gt 0 ] && rows+=("$1=$(join "${found[@]}")") && have[$1]=1
  return 0
}
# Each algorithm's kept weights, then the other weights of V2_WEIGHTS it was evaluated with.
algo_rows() {
  local w
  row "$2" "$1" ""
  for w in ${V2_WEIGHTS:-}; do [ "$w" = policy.pt ] || row "$2 (${w%.pt})" "$1" "-${w%.pt}"; done
}
for split in "${splits[@]}"; do
  echo "### $split"
  rows=() compare=()
  declare -A have=()
  algo_rows bc BC
  # What `illc eval --run` evaluates beside an ILLC run: its BC prior (on the expert's paths alone
  # with the cpu preset, whose rounds replace the offline SPTA paths) and its closed-loop prior.
  row "ILLC's BC prior" illc -prior
  row "Closed-loop SPTA (the ILLC run's)" illc -closed_loop
  algo_rows gail GAIL
  algo_rows dagger "DAgger (closed-loop SPTA)"
  algo_rows illc ILLC
  # Paired by seed against BC: the BC runs (V2_ALGOS holds bc) when there are any, else the
  # ILLC runs' own priors.
  base=BC
  [ -z "${have[BC]:-}" ] && [ -n "${have["ILLC's BC prior"]:-}" ] && base="ILLC's BC prior"
  if [ -n "${have[$base]:-}" ]; then
    for name in ILLC "Closed-loop SPTA (the ILLC run's)" GAIL "DAgger (closed-loop SPTA)"; do
      [ -n "${have[$name]:-}" ] && compare+=(--compare "$name:$base")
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
