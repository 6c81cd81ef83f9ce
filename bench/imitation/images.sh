#!/usr/bin/env bash
# Image mode side by side (issue "the adversarial phase with a referee", item 3): imitation's BC,
# GAIL and AIRL and ours (the cpu preset's BC, GAIL and ILLC) on RGB-D at 80×64, with the cpu
# preset's demonstrations and budget, seeds paired, scored on `val` alone (20 episodes a scene),
# then compare.py's table.
#
#   bash bench/imitation/images.sh                        # seeds 0–4, benchmark seed 0
#   REF_SEEDS="0" REF_ALGOS="airl" bash bench/imitation/images.sh
#
# Ours: a bench/v2_results.sh root's finished runs are scored where REF_OURS holds them
# (bc-sS, illc-sS and gail-sS; out/v2-table3/illc by default, Table III's ILLC root, which has
# no GAIL), else trained here with the cpu preset. REF_ROOT (out/referee-images): the results;
# REF_SEEDS (0 1 2 3 4), REF_ALGOS (bc gail airl); ECMSIM_SEED, ECMSIM_OUT, ECMSIM_PORT (7458) as
# bench/v2_results.sh. Builds the referee's venv first (bench/imitation/setup.sh).
set -euo pipefail
cd "$(dirname "$0")/../.."
source scripts/bench_prelude.sh
bash bench/imitation/setup.sh
root=${REF_ROOT:-$out/referee-images}
ours=${REF_OURS:-$out/v2-table3/illc}
mkdir -p "$root"
endpoint="tcp/127.0.0.1:${ECMSIM_PORT:-7458}"
start_server "$bench" "$endpoint" "$root/serve-${ECMSIM_PORT:-7458}.log" --renderer auto
ref=bench/imitation/.venv/bin/python
declare -A mine=([bc]=bc [gail]=gail [airl]=illc)
for s in ${REF_SEEDS:-0 1 2 3 4}; do
  for a in ${REF_ALGOS:-bc gail airl}; do
    theirs="$root/imitation-$a-s$s"
    [ -f "$theirs/result.json" ] || "$ref" bench/imitation/train.py --observation images --algo "$a" --seed "$s" \
      --server "$endpoint" --demo-scenes 0 --rate 32 --bc-epochs 10 --envs 32 --n-steps 32 --frames 10240 \
      --reward-sees-action no --out "$theirs" > "$theirs.log" 2>&1
    ourdir="$root/ecmsim-$a-s$s" from=()
    [ -f "$ours/${mine[$a]}-s$s/policy.pt" ] && from=(--from-run "$ours/${mine[$a]}-s$s")
    [ -f "$ourdir/result.json" ] || "$ECMSIM_VENV/bin/python" bench/imitation/ours.py --observation images \
      --algo "$a" --seed "$s" --server "$endpoint" --out "$ourdir" "${from[@]}" > "$ourdir.log" 2>&1
  done
done
"$ECMSIM_VENV/bin/python" bench/imitation/compare.py "$root"/*/result.json
