#!/usr/bin/env bash
# Sourced by scripts/run.sh and scripts/test.sh. On a fresh clone the venv (pip: mostly downloading
# and unpacking) and cargo's build are the two longest set-up steps, and one waits on the network
# while the other has the cores, so the venv is made in the background while cargo compiles.
#
#   venv_start   # scripts/setup_python.sh in the background; killed if the script exits before…
#   venv_wait    # …this: waits for it (a failed install fails the script), then sets ECMSIM_VENV

venv_start() {
  bash scripts/setup_python.sh &
  venv_job=$!
  # pip is the script's child: kill it too, or it would go on installing after a failed build.
  trap 'pkill -P "$venv_job" 2>/dev/null; kill "$venv_job" 2>/dev/null; true' EXIT
}

venv_wait() {
  wait "$venv_job"
  trap - EXIT
  source scripts/setup_python.sh  # installed by now: only checks its stamp and sets ECMSIM_VENV
}
