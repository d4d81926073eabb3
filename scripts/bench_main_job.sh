#!/usr/bin/env bash
# The main job's benchmark: wall time from start to the last figure, after the build, over
# several runs in one session (the machine is shared: compare the runs with each other, not with
# a fixed number). Goal: under 1 s, the co-simulation itself at least 20 times faster than real
# time.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-5}
cargo build --release --quiet
./target/release/flexjoint fmu >/dev/null
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
ln -s "$PWD/fmu" "$dir/fmu"
for i in $(seq "$runs"); do
  start=$(date +%s.%N)
  (cd "$dir" && "$OLDPWD/target/release/flexjoint" > "$dir/log.txt")
  end=$(date +%s.%N)
  cosim=$(grep "co-simulation wall time" "$dir/log.txt" | sed 's/.*time: *//')
  printf 'run %d: %.3f s from start to the last figure; co-simulation %s\n' \
    "$i" "$(awk "BEGIN { print $end - $start }")" "$cosim"
done
