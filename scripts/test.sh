#!/usr/bin/env bash
# The project's test command (README): installs what the tests need on a new machine, builds the
# FMUs, then runs the Rust and the Python tests.
set -euo pipefail
cd "$(dirname "$0")/.."

# fmi-sys runs bindgen, which needs libclang.
if ! ls /usr/lib/llvm-*/lib/libclang*.so* >/dev/null 2>&1; then
  echo "== installing libclang-dev (for fmi-sys's bindgen)"
  if [ "$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libclang-dev
fi

echo "== cargo fmt --check, clippy"
cargo fmt --all -- --check
cargo clippy --release --all-targets -- -D warnings

echo "== Rust tests"
cargo test --release

if [ -d python/tests ] && ls python/tests/test_*.py >/dev/null 2>&1; then
  echo "== FMUs"
  cargo run --release -- fmu
  echo "== Python environment (.venv)"
  [ -x .venv/bin/python ] || python3 -m venv .venv
  .venv/bin/pip install -q --disable-pip-version-check -r python/requirements.txt
  echo "== Python tests"
  .venv/bin/python -m pytest -q python/tests
fi
