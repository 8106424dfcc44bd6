#!/usr/bin/env bash
# The GPU figures docs/benchmarks.md ("On an NVIDIA GPU") asks for, in one command, on a machine with
# an NVIDIA GPU where `make setup` ran (it picks the CUDA libtorch there). Not run by any test; not
# yet run at all (no GPU machine that can run the set-up was at hand). Writes everything under OUT.
#   1. doctor's libtorch / gpu / rendering lines and nvidia-smi's view of the card;
#   2. the paper-size FoMoVLA (random weights), bf16, batch 1..32, per stage;
#   3. episodes per hour with 8 and 16 workers rendering on the GPU (EGL), demo FoMoVLA on CUDA,
#      libero_spatial, full budgets; and the same 8 workers with --render-backend cpu and with the
#      zero policy, whose differences give rendering's and the policy's share of an episode.
# Usage: bash scripts/gpu_bench.sh [OUT]   (default runs/gpu-bench-DATE)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/fomo-eval
OUT=${1:-runs/gpu-bench-$(date +%Y%m%d-%H%M%S)}
mkdir -p "$OUT"
exec > >(tee "$OUT/summary.txt") 2>&1
$BIN doctor | grep -E ' (libtorch|gpu|rendering) ' || true
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
$BIN policy bench harness/fomovla/presets/paper.json --batch 1,2,4,8,16,32 --calls 20 --device cuda --dtype bf16 --stages
[ -f runs/demo-fomovla/model.safetensors ] || $BIN policy init-demo runs/demo-fomovla
episodes_per_hour() { # NAME ARGS...: 2 trials of each of the 10 tasks; wall time -> episodes/hour
  local name=$1; shift
  local t0=$SECONDS
  $BIN run libero-spatial --trials 2 --out "$OUT/$name" "$@" >/dev/null || true
  local n; n=$(wc -l < "$OUT/$name/episodes.jsonl")
  echo "$name: $n episodes in $((SECONDS - t0)) s = $((n * 3600 / (SECONDS - t0 + 1))) episodes/hour"
}
demo=(--policy fomovla:runs/demo-fomovla --device cuda --dtype bf16)
episodes_per_hour gpu-egl-w8 "${demo[@]}" --workers 8
episodes_per_hour gpu-egl-w16 "${demo[@]}" --workers 16
episodes_per_hour cpu-render-w8 "${demo[@]}" --workers 8 --render-backend cpu
episodes_per_hour zero-policy-w8 --policy zero --workers 8
echo "renderers recorded:"; grep -ho '"renderer": *"[^"]*"' "$OUT"/*/run.json | sort | uniq -c
