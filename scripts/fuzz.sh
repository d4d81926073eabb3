#!/usr/bin/env bash
# The fuzz targets of fuzz/ (docs/fuzzing.md): builds them with cargo-fuzz (libFuzzer, AddressSanitizer)
# and runs each over its checked-in corpus for a short, bounded time (FUZZ_SECONDS, default 15), as CI
# does; `scripts/fuzz.sh 1200 datagram` runs one target for 20 minutes (a campaign). New inputs go to a
# scratch corpus, never into the checked-in one; a crash stops the script with the input's path.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${1:-${FUZZ_SECONDS:-15}}"
shift || true
# cargo-fuzz needs the nightly-only -Z flags of the sanitizers; the machine's stable toolchain
# accepts them with RUSTC_BOOTSTRAP (the flags, not a nightly compiler, are what it needs).
export RUSTC_BOOTSTRAP=1
command -v cargo-fuzz >/dev/null 2>&1 || cargo install cargo-fuzz --locked --version 0.13.2
cargo fuzz build -O
targets=("$@")
[ ${#targets[@]} -gt 0 ] || mapfile -t targets < <(cargo fuzz list)
scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT
for t in "${targets[@]}"; do
  mkdir -p "$scratch/$t" "fuzz/corpus/$t"
  echo "== fuzz $t, ${seconds} s over fuzz/corpus/$t"
  log="$scratch/$t.log"
  if ! cargo fuzz run -O "$t" "$scratch/$t" "fuzz/corpus/$t" -- \
    -max_total_time="$seconds" -timeout=10 -rss_limit_mb=4096 -print_final_stats=1 >"$log" 2>&1; then
    tail -n 60 "$log"
    echo "fuzz target $t failed: the input that did it is under fuzz/artifacts/$t/" >&2
    exit 1
  fi
  grep -E "^#[0-9]+ +(DONE|INITED)|^stat::(number_of_executed_units|peak_rss_mb|new_units_added)" "$log" || true
done
