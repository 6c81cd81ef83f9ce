#!/usr/bin/env bash
# The evaluations behind docs/results.md's tables, kept in the repository: `results/NAME/` holds
# each finished `eval.json` of a bench/v2_results.sh root (RUN/eval-SPLIT.json, the baselines'
# as BASELINE-SPLIT.json; compact JSON), so that a table can be summarized again, and its job
# resumed, on a machine that no longer has the runs.
#
#   bash bench/v2_archive.sh save out/v2-seed11        # root → results/v2-seed11 (new files only)
#   bash bench/v2_archive.sh restore out/v2-seed11     # results/v2-seed11 → root (missing ones only)
#
# RESULTS_DIR: the archive (results/NAME, NAME the root's folder name; bench/v2_table3.sh sets
# results/v2-table3/VARIANT). Needs python3 only.
set -euo pipefail
cd "$(dirname "$0")/.."
mode=${1:?usage: v2_archive.sh save|restore ROOT}
root=${2:?usage: v2_archive.sh save|restore ROOT}
archive=${RESULTS_DIR:-results/$(basename "$root")}
case $mode in
  save)
    [ -d "$root" ] || { echo "v2_archive: no root $root" >&2; exit 1; }
    mkdir -p "$archive"
    n=0
    for f in "$root"/*/eval.json "$root"/*/eval-*/eval.json; do
      [ -f "$f" ] || continue
      # A baseline linked from another root (Table III's variants) is archived with that root.
      [ -L "$(dirname "$f")" ] && continue
      rel=${f#"$root"/} rel=${rel%/eval.json}  # bc-s0/eval-test or expert-test
      case $rel in */eval-*) name="${rel%%/*}/${rel#*/eval-}.json" ;; *) name="$rel.json" ;; esac
      [ -f "$archive/$name" ] && continue
      mkdir -p "$(dirname "$archive/$name")"
      python3 -c 'import json, sys; json.dump(json.load(open(sys.argv[1])), open(sys.argv[2], "w"), separators=(",", ":"))' \
        "$f" "$archive/$name.tmp"
      mv "$archive/$name.tmp" "$archive/$name"
      n=$((n + 1))
    done
    echo "v2_archive: $n new evaluation(s) in $archive" >&2
    ;;
  restore)
    [ -d "$archive" ] || exit 0
    n=0
    for f in "$archive"/*.json "$archive"/*/*.json; do
      [ -f "$f" ] || continue
      rel=${f#"$archive"/} rel=${rel%.json}
      case $rel in */*) dir="$root/${rel%%/*}/eval-${rel#*/}" ;; *) dir="$root/$rel" ;; esac
      [ -f "$dir/eval.json" ] && continue
      mkdir -p "$dir"
      cp "$f" "$dir/eval.json"
      n=$((n + 1))
    done
    echo "v2_archive: $n evaluation(s) restored from $archive into $root" >&2
    ;;
  *) echo "v2_archive: unknown mode $mode (save or restore)" >&2; exit 2 ;;
esac
