#!/usr/bin/env bash
# The project's test command (README): installs what the tests need on a new machine, builds the
# FMUs, then runs the Rust and the Python tests.
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian packages, installed only when what the tests use is missing. Each guard asks for the exact
# thing: a C compiler (the cc crate builds the FMI 2.0 logger; the tests compile the C headers), a
# C++ compiler (libfuzzer-sys builds libFuzzer), and a Python that can make a virtual environment
# with pip.
need=()
command -v gcc >/dev/null 2>&1 || need+=(gcc libc6-dev)
command -v g++ >/dev/null 2>&1 || need+=(g++)  # libFuzzer, for the fuzz targets
command -v python3 >/dev/null 2>&1 || need+=(python3)
python3 -c 'import venv, ensurepip' >/dev/null 2>&1 || need+=(python3-venv)
command -v ip >/dev/null 2>&1 || need+=(iproute2)  # tests/network.rs: its two hosts (namespaces)
if [ ${#need[@]} -gt 0 ]; then
  echo "== installing ${need[*]}"
  if [ "$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}"
fi

echo "== cargo fmt --check, clippy (the root package and the Python extension)"
cargo fmt --all -- --check
(cd fuzz && cargo fmt -- --check)  # its own workspace
cargo clippy --release --workspace --all-targets -- -D warnings

echo "== Rust tests"
cargo test --release

echo "== FMUs"
cargo run --release -- fmu
echo "== Python environment (.venv)"
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/pip install -q --disable-pip-version-check -r python/requirements.txt
# The package: its build backend packages the FMUs into it, then maturin builds the extension in
# the shared target/ (reusing the build above) and the wheel, which pip installs. No build
# isolation: maturin comes from .venv (requirements.txt), and nothing is fetched for the build.
echo "== Python package (python/flexjoint)"
.venv/bin/pip install -q --disable-pip-version-check --no-build-isolation --no-deps --force-reinstall ./python/flexjoint
echo "== Python tests"
.venv/bin/python -m pytest -q python/tests

echo "== fuzz targets: each over its checked-in corpus for a short time (docs/fuzzing.md)"
bash scripts/fuzz.sh "${FUZZ_SECONDS:-15}"
