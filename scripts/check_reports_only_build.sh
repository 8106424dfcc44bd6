#!/usr/bin/env bash
# fomo-eval without its `native` feature (FoMoVLA on libtorch): `cargo build --release --locked -p
# fomo-eval --no-default-features` links no libtorch and keeps runs with policy servers, built-ins and
# the expert, demos, report, view, compare, history, nightly, slurm and merge.
#   (no argument)  what `make test` checks, in seconds: that build's dependency graph holds no
#                  libtorch crate (torch-sys, tch, fomo-fomovla).
#   --build        also builds it and tries it: no libtorch among its libraries, a zero-policy run,
#                  its report and view, and `--policy fomovla:...` and `policy info` refused naming
#                  the build. Then the default binary is built again. Not in `make test`: 12 shared
#                  crates (regex, digest, flate2, ...) resolve with fewer features there, so about
#                  100 crates compile a second time (~10 min on 2 cores, measured 2026-12-25).
set -euo pipefail
cd "$(dirname "$0")/.."
graph=$(cargo tree --locked -p fomo-eval --no-default-features -e normal,build --prefix none)
if grep -qE '^(torch-sys|tch|fomo-fomovla) ' <<<"$graph"; then
  echo "fomo-eval --no-default-features still depends on libtorch:"
  grep -E '^(torch-sys|tch|fomo-fomovla) ' <<<"$graph" | sort -u
  exit 1
fi
echo "fomo-eval --no-default-features depends on no libtorch crate"
[ "${1:-}" = --build ] || exit 0

trap 'cargo build --release --locked -p fomo-eval -q' EXIT
cargo build --release --locked -p fomo-eval --no-default-features -q
bin=target/release/fomo-eval
if ldd "$bin" | grep -i torch; then
  echo "the reports-only binary links libtorch"
  exit 1
fi
tmp=$(mktemp -d)
"$bin" run libero-spatial --tasks 0 --trials 1 --max-steps 2 --policy zero --out "$tmp/run" >/dev/null
"$bin" report "$tmp/run" --format md >/dev/null
"$bin" view "$tmp/run" >/dev/null
refused() {
  local out
  if out=$("$@" 2>&1); then
    echo "not refused: $*"
    exit 1
  fi
  grep -q "built without it" <<<"$out" || { echo "refused without naming the build: $out"; exit 1; }
}
refused "$bin" run libero-spatial --tasks 0 --trials 1 --policy fomovla:checkpoints/fomovla-cpu-libero-object --out "$tmp/no"
refused "$bin" policy info checkpoints/fomovla-cpu-libero-object
rm -rf "$tmp"
echo "the reports-only binary links no libtorch, runs, reports and views; FoMoVLA is refused naming the build"
