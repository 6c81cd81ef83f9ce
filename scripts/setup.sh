#!/usr/bin/env bash
# Installs what a fresh Debian machine lacks for building and testing ECMSim. Idempotent and
# quiet when everything is already there. Sourced by scripts/test.sh and scripts/run.sh.
set -euo pipefail

# openssl: the TLS test makes its certificates with it; docker-compose: the test command
# validates docker-compose.yml with it (no engine needed); chromium: the web viewer's test loads
# `illc view --web`'s page in it, headless (agents-py/tests/test_viewer_web.py).
apt_packages=(mesa-vulkan-drivers libvulkan1 pkg-config openssl docker-compose chromium)
missing=()
for p in "${apt_packages[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}" >&2
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found; install a Rust toolchain (rustup) first" >&2
  exit 1
fi
for c in clippy rustfmt; do
  rustup component list --installed 2>/dev/null | grep "^$c" > /dev/null || rustup component add "$c"
done

# Vulkan (lavapipe) warns on every start unless XDG_RUNTIME_DIR is a private directory.
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "${XDG_RUNTIME_DIR}" ]; then
  export XDG_RUNTIME_DIR="${TMPDIR:-/tmp}/ecmsim-xdg-$(id -u)"
  mkdir -p "$XDG_RUNTIME_DIR"
  chmod 700 "$XDG_RUNTIME_DIR"
fi
