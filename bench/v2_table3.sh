#!/usr/bin/env bash
# Table III (docs/results.md, "How to reproduce"), the paper's ablation of the paper's ILLC, across training seeds:
# the cpu preset's ILLC and one variant per thing taken away, each trained and evaluated by
# bench/v2_results.sh in a root of its own (its BC prior, then ILLC from it), then summarized with
# each variant paired by seed against ILLC.
#
#   bash bench/v2_table3.sh                                  # seeds 0–4 into out/v2-table3/
#   T3_SEEDS="0 1 2 3 4" T3_VARIANTS="nodepth" V2_JOBS=2 OMP_NUM_THREADS=1 bash bench/v2_table3.sh
#
# Variants (T3_VARIANTS, all by default), as the paper's rows and `illc experiment ablation`:
#   illc     the cpu preset (SPTA@32x; T3_ILLC=DIR reuses the ILLC runs of a bench/v2_results.sh
#            root instead, e.g. the Table II runs)
#   spta8    SPTA@8x
#   nospta   w/o SPTA: the expert's paths alone (spta_rate=0)
#   noprior  w/o prior policy: bc_epochs=0, the adversarial phase from random weights
#   nodepth  w/o depth: use_depth=false, the policy sees RGB alone
# Seeds are the outer loop; each variant's evaluations are archived in results/v2-table3/VARIANT
# (bench/v2_archive.sh), from which a stopped job resumes. T3_ARGS: `illc train` arguments every
# variant gets. V2_JOBS, V2_SPLITS, V2_EPISODES_LARGE (20 here), OMP_NUM_THREADS, ECMSIM_SEED: as
# bench/v2_results.sh. The expert, random and servo baselines are evaluated once, in the first
# root, and linked into the others.
set -euo pipefail
cd "$(dirname "$0")/.."
root=${T3_ROOT:-out/v2-table3}
seeds=${T3_SEEDS:-0 1 2 3 4}
variants=${T3_VARIANTS:-illc spta8 nospta noprior nodepth}
export V2_EPISODES_LARGE=${V2_EPISODES_LARGE:-20}
declare -A args=([illc]="" [spta8]="--set bc.spta_rate=8" [nospta]="--set bc.spta_rate=0" [noprior]="--set bc.epochs=0"
  [nodepth]="--set net.use_depth=false")
declare -A algos=([illc]="bc illc" [spta8]="bc illc" [nospta]="bc illc" [noprior]=illc [nodepth]="bc illc")
declare -A name=([illc]="ILLC" [spta8]="SPTA@8x" [nospta]="w/o SPTA" [noprior]="w/o prior policy"
  [nodepth]="w/o depth")
mkdir -p "$root"
read -r -a splits <<< "${V2_SPLITS:-test test-large}"
for v in $variants; do
  [ -n "${args[$v]+x}" ] || { echo "error: unknown variant $v (have: ${!args[*]})" >&2; exit 2; }
done
# The expert, random and servo baselines: evaluated in the first root, linked into the others.
first=""
for v in $variants; do
  [ "$v" = illc ] && [ -n "${T3_ILLC:-}" ] && continue
  mkdir -p "$root/$v"
  if [ -n "$first" ]; then
    for b in expert random servo; do
      for sp in "${splits[@]}"; do
        [ -e "$root/$v/$b-$sp" ] || [ -L "$root/$v/$b-$sp" ] || ln -s "../$first/$b-$sp" "$root/$v/$b-$sp"
      done
    done
  fi
  first=${first:-$v}
done
# Seeds outer, variants inner: a job stopped part way leaves every row with the same seeds.
for s in $seeds; do
  for v in $variants; do
    [ "$v" = illc ] && [ -n "${T3_ILLC:-}" ] && continue
    own=bc
    [ "$v" = noprior ] && own=own
    # Only ILLC is evaluated: the variants' BC runs are their priors, not rows of this table.
    RESULTS_DIR="results/$(basename "$root")/$v" V2_ROOT="$root/$v" V2_SEEDS="$s" V2_ALGOS=${algos[$v]} \
      V2_EVAL_ALGOS=illc V2_ILLC_PRIOR=$own V2_TRAIN_ARGS="${T3_ARGS:-} ${args[$v]}" \
      bash bench/v2_results.sh > "$root/$v-s$s.md"
  done
done
illc=${ECMSIM_VENV:-.venv}/bin/illc
n_seeds=$(wc -w <<< "$seeds")
for split in "${splits[@]}"; do
  echo "### $split"
  rows=() compare=() complete=() complete_illc=""
  for v in illc spta8 nospta noprior nodepth; do
    dir="$root/$v"
    [ "$v" = illc ] && [ -n "${T3_ILLC:-}" ] && dir=$T3_ILLC
    found=()
    for s in $seeds; do
      [ -f "$dir/illc-s$s/eval-$split/eval.json" ] && found+=("$dir/illc-s$s/eval-$split")
    done
    [ ${#found[@]} -gt 0 ] || continue
    rows+=("${name[$v]}=$(IFS=,; echo "${found[*]}")")
    # Paired by position: only variants evaluated at every seed are compared, with ILLC at all.
    if [ "${#found[@]}" -eq "$n_seeds" ]; then
      if [ "$v" = illc ]; then complete_illc=1; else complete+=("${name[$v]}"); fi
    fi
  done
  [ ${#rows[@]} -gt 0 ] || { echo "no evaluated runs under $root"; continue; }
  if [ -n "$complete_illc" ]; then
    for c in "${complete[@]}"; do compare+=(--compare "$c:${name[illc]}"); done
  fi
  "$illc" summarize "${rows[@]}" "${compare[@]}"
done
