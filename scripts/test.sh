#!/usr/bin/env bash
# The test command of the README (`make test`, which .ci/run calls): set-up if needed, then every
# test, each stage timed; a per-stage summary is printed at the end, also when a stage fails.
set -uo pipefail
cd "$(dirname "$0")/.."
summary=()
status=0
stage() {
  local name=$1
  shift
  local t0=$SECONDS
  "$@"
  local rc=$?
  summary+=("$(printf '%-24s %6ss  %s' "$name" $((SECONDS - t0)) "$([ $rc -eq 0 ] && echo ok || echo "FAILED ($rc)")")")
  return $rc
}
report() {
  printf '\n\033[1m[test] stage times\033[0m\n'
  printf '  %s\n' "${summary[@]}"
  printf '  %-24s %6ss\n' total "$SECONDS"
}
trap report EXIT
stage setup bash scripts/setup.sh --with-test-packages || exit 1
# Test-only system packages: a real single-node Slurm for tests/slurm.rs (Debian's slurm-wlm, munge).
stage "slurm packages" bash scripts/slurm_local.sh install || status=1
stage "rustfmt --check" cargo fmt --all -- --check || status=1
stage "feature unification" bash scripts/check_feature_unification.sh || status=1
stage "reports-only graph" bash scripts/check_reports_only_build.sh || status=1
stage "clippy -D warnings" cargo clippy --release --locked --workspace --all-targets -q -- -D warnings || status=1
# Every test binary in one cargo call (the crates compile in parallel); the stages below only run them.
stage "build tests" cargo test --release --locked --workspace --no-run -q || status=1
stage "cargo test (unit)" cargo test --release --locked --workspace --lib --bins || status=1
for t in tests/*.rs; do
  name=$(basename "$t" .rs)
  stage "cargo test $name" cargo test --release --locked --test "$name" || status=1
done
stage ruff .venv-lint/bin/ruff check --quiet . || status=1
# pytest in two processes side by side: its tests are single-threaded Python and physics (a pytest
# process keeps ~0.9 of the two cores busy); the reference-loop trials and most of the LIBERO-Plus
# loop tests (test_liberoplus_loop.py) are about half of its time (measured: 270 s / 345 s halves
# before the noise and env-group tests moved to the first, 318 s / 303 s after).
pytest_halves() {
  local a b rc=0 log_a log_b
  log_a=$(mktemp) log_b=$(mktemp)
  local slow="test_trials_sit or test_robot_instances or test_language_layout_and_background"
  .venv/bin/python -m pytest -q -p no:cacheprovider bridge_py/tests -k "not ($slow)" > "$log_a" 2>&1 & a=$!
  .venv/bin/python -m pytest -q -p no:cacheprovider bridge_py/tests -k "$slow" > "$log_b" 2>&1 & b=$!
  wait $a || rc=1
  wait $b || rc=1
  cat "$log_a" "$log_b"
  rm -f "$log_a" "$log_b"
  return $rc
}
stage pytest pytest_halves || status=1
# The Python package (python/fomo_eval) in its numpy-only virtualenv, against the release binary.
stage "pytest python package" .venv-pyapi/bin/python -m pytest -q -p no:cacheprovider python/tests || status=1
# The reliability drill, small (docs/reliability.md has the full one and its last numbers).
stage "drill (small)" .venv/bin/python scripts/drill.py --kills 2 --no-full-disk || status=1
exit $status
