#!/usr/bin/env bash
# The CUDA install path, tried on any machine (`make try-cuda-install`; not part of `make test`: it
# downloads ~2.9 GB of nvidia-* wheels and relinks). Forces the CUDA libtorch (FOMO_TORCH=cuda), checks
# that the binary loads libtorch_cuda.so, shows what `doctor` says, runs the test suite on it (on a
# machine without a GPU, --device cuda must answer with one "no CUDA device" line: tests/fomovla.rs),
# and puts back the variant this machine picks by itself (FOMO_TORCH=auto), also when a step fails.
#   QUICK=1  only the FoMoVLA tests (tests/fomovla.rs) instead of the whole suite.
set -uo pipefail
cd "$(dirname "$0")/.."
log() { printf '\033[1m[try-cuda]\033[0m %s\n' "$*"; }
restore() {
  log "putting back the libtorch this machine picks (FOMO_TORCH=${FOMO_TORCH_AFTER:-auto})"
  FOMO_TORCH=${FOMO_TORCH_AFTER:-auto} bash scripts/setup.sh >/dev/null || log "restoring failed: run make setup"
}
trap restore EXIT
t0=$SECONDS
FOMO_TORCH=cuda bash scripts/setup.sh || { log "set-up with FOMO_TORCH=cuda failed"; exit 1; }
log "set-up with the CUDA libtorch: $((SECONDS - t0)) s"
status=0
if readelf -d target/release/fomo-eval | grep -q 'libtorch_cuda.so'; then
  log "target/release/fomo-eval links libtorch_cuda.so"
else
  log "FAILED: target/release/fomo-eval does not link libtorch_cuda.so"; status=1
fi
target/release/fomo-eval doctor | grep -E '^(ok|FAIL) +(libtorch|gpu)' || true
t1=$SECONDS
if [ "${QUICK:-0}" = 1 ]; then
  FOMO_TORCH=cuda cargo test --release --locked --test fomovla || status=1
else
  FOMO_TORCH=cuda bash scripts/test.sh || status=1
fi
log "tests on the CUDA libtorch: $((SECONDS - t1)) s, $([ $status -eq 0 ] && echo passed || echo FAILED)"
exit $status
