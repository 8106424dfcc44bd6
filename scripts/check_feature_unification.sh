#!/usr/bin/env bash
# Checks that `cargo build` (the set-up's release build) and `cargo test --workspace` resolve every
# dependency with the same features. When they differ, cargo compiles the differing crates, and all
# crates above them, twice; a difference under rerun costs ~100 crates (minutes in `make test`).
# On failure it prints the differing lines: pin those features in harness/fomo-eval/Cargo.toml (see
# the rustix line there).
set -euo pipefail
cd "$(dirname "$0")/.."
features() { cargo tree --locked "$@" -f '{p} {f}' --prefix none | sed 's/ (\*)$//' | grep -v '^$' | sort -u; }
build=$(features -p fomo-eval -e normal,build)
test=$(features --workspace -e normal,build,dev)
# Every (crate, features) the build compiles must be one the tests compile too; crates only the
# tests use (tempfile, ...) are fine.
diff=$(comm -23 <(echo "$build") <(echo "$test"))
if [ -n "$diff" ]; then
  echo "compiled by cargo build but not with these features by cargo test (crate version features):"
  echo "$diff"
  exit 1
fi
echo "cargo test reuses every dependency cargo build compiles (same features)"
