#!/usr/bin/env bash
# The protocol crate must stay implementable from any language: it may depend only on serde,
# rmp-serde, serde_bytes and thiserror.
set -euo pipefail
cd "$(dirname "$0")/.."
allowed="serde rmp-serde serde_bytes thiserror"
deps=$(cargo tree -p ecmsim-protocol --edges normal --depth 1 --prefix none --offline \
  | tail -n +2 | awk '{print $1}' | sort -u)
for d in $deps; do
  case " $allowed " in
    *" $d "*) ;;
    *) echo "protocol depends on '$d', which is not allowed (only: $allowed)" >&2; exit 1 ;;
  esac
done
echo "protocol dependencies ok: ${deps//$'\n'/ }"
