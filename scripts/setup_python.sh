#!/usr/bin/env bash
# Creates .venv with agents-py (editable) and its pinned dependencies. Idempotent: reinstalls only
# when pyproject.toml or constraints.txt changed. Sourced by scripts/test.sh and scripts/run.sh.
set -euo pipefail

venv=${ECMSIM_VENV:-.venv}
if ! python3 -m venv --help >/dev/null 2>&1; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends python3-venv python3-pip >/dev/null
fi
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
stamp="$venv/.agents-py.stamp"
want=$(cat agents-py/pyproject.toml agents-py/constraints.txt | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: installing agents-py and its dependencies into $venv (torch is large: minutes)" >&2
  # torch from PyPI brings its CUDA libraries: about 6 GB installed, 3 GB more while unpacking.
  free_gb=$(df -Pk "$(dirname "$venv")" | awk 'NR == 2 { print int($4 / 1048576) }')
  if [ "$free_gb" -lt 10 ]; then
    echo "setup: warning: only $free_gb GB free beside $venv; installing torch needs about 9 GB" >&2
  fi
  "$venv/bin/pip" install -q --no-cache-dir --upgrade pip
  "$venv/bin/pip" install -q --no-cache-dir -c agents-py/constraints.txt -e "agents-py[test]"
  echo "$want" > "$stamp"
fi
export ECMSIM_VENV="$venv"
