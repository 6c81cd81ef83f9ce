#!/usr/bin/env bash
# The test command (README): install what is missing, then format check, lints and all tests.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
source scripts/venv_background.sh
venv_start  # while cargo compiles and tests

echo "== cargo fmt --check" >&2
cargo fmt --all --check
echo "== cargo clippy -D warnings" >&2
cargo clippy --release --workspace --all-targets -- -D warnings
echo "== protocol crate dependencies" >&2
scripts/check_protocol_deps.sh
echo "== docker-compose.yml (validated without an engine)" >&2
docker-compose -f docker-compose.yml config -q
echo "== cargo test" >&2
cargo test --release --workspace

echo "== python (agents-py): ruff, pytest against a real server" >&2
venv_wait
"$ECMSIM_VENV/bin/ruff" check agents-py tests bench/imitation scripts
"$ECMSIM_VENV/bin/ruff" format --check agents-py tests bench/imitation scripts
ECMSIM_BIN="$PWD/target/release/ecmsim" "$ECMSIM_VENV/bin/pytest" -q agents-py

echo "== system tests (tests/): the protocol conformance suite against a real server" >&2
ECMSIM_BIN="$PWD/target/release/ecmsim" "$ECMSIM_VENV/bin/pytest" -q -p no:cacheprovider tests/conformance
echo "== system tests (tests/): a router, servers and trainers as processes (kills, restarts); the GPU check, stages 1–2" >&2
ECMSIM_BIN="$PWD/target/release/ecmsim" "$ECMSIM_VENV/bin/pytest" -q -p no:cacheprovider tests/system
