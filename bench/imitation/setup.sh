#!/usr/bin/env bash
# Builds the referee's venv, bench/imitation/.venv, from requirements.txt (idempotent: a stamp
# holds the requirements' hash). Its own venv: the `imitation` library pins gymnasium 0.29 and
# stable-baselines3 2.2.1, which the learner's venv (gymnasium 1.x) cannot hold. About 5 GB with
# torch's CUDA wheels (PyPI's torch), a few minutes on a fast link.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
venv=$here/.venv
stamp=$venv/.requirements.sha256
want=$(sha256sum "$here/requirements.txt" | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --disable-pip-version-check -r "$here/requirements.txt"
echo "$want" > "$stamp"
