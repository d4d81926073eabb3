#!/usr/bin/env bash
# CI: regenerates crates/fmi-sys's bindings from the official FMI headers with bindgen and fails on
# any difference from the checked-in ones. Only this check needs libclang; the project does not.
set -euo pipefail
cd "$(dirname "$0")/.."

# bindgen loads libclang.so at run time and needs clang's own headers (stddef.h, stdint.h); Debian's
# libclang-dev provides both. Look for that very file: libclang-cpp.so, which images ship, is not it.
if ! compgen -G "/usr/lib/llvm-*/lib/libclang.so" >/dev/null; then
  echo "== installing libclang-dev (for bindgen)"
  if [ "$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libclang-dev
fi

echo "== FMI bindings against the official headers"
cargo run --release --quiet --manifest-path tools/fmi-bindgen/Cargo.toml -- --check
