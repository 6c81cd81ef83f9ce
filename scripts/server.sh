#!/usr/bin/env bash
# `start_server SCENES ENDPOINT LOG [ARGS...]`: starts `ecmsim serve` on SCENES in the background,
# listening on ENDPOINT, its log in LOG, and waits until it answers `info` (up to 60 s; on failure
# prints the log's tail and exits). Sets SERVER_PID; `stop_server` ends it and is also run on exit.
# Sourced by scripts/run.sh and scripts/bench_prelude.sh after setup_python.sh (it needs .venv).

start_server() {
  local scenes=$1 endpoint=$2 log=$3
  shift 3
  target/release/ecmsim serve --scenes "$scenes" --listen "$endpoint" "$@" 2> "$log" &
  SERVER_PID=$!
  trap stop_server EXIT
  for _ in $(seq 300); do
    "$ECMSIM_VENV/bin/ecmsim-agents" --endpoint "$endpoint" info >/dev/null 2>&1 && return 0
    if ! kill -0 "$SERVER_PID" 2>/dev/null; then break; fi
    sleep 0.2
  done
  echo "error: the ecmsim server on $endpoint did not come up; the end of $log:" >&2
  tail -20 "$log" >&2
  stop_server
  exit 1
}

stop_server() {
  if [ -n "${SERVER_PID:-}" ]; then
    kill "$SERVER_PID" 2>/dev/null || true
    wait "$SERVER_PID" 2>/dev/null || true
    SERVER_PID=
  fi
  trap - EXIT
}
