#!/usr/bin/env bash
# The CPU training recipe of issue #33, in three resumable stages (run it again after an interruption:
# each stage continues where it stopped, a finished stage is skipped):
#   1. expert demonstrations of held-out scenes (`demos --scenes drawn`, 256x256 as the suites render),
#   2. `policy train` of the CPU preset (harness/fomovla/presets/cpu.json) on them,
#   3. the trained checkpoint on the official init states (`run`, held out from training).
# Long: run it in the background (`make train-cpu`); logs under $OUT/logs. Never part of CI.
# Knobs (environment): OUT, SUITE, EPISODES (demonstrations per task), STEPS, BATCH, LR, TRIALS, WORKERS,
# UNTIL (demos | train | eval: the last stage to run), FORESIGHT (the foresight objective's weight, the
# paper's 0.1; unset: the action objective alone, as the committed checkpoint was trained). Another OUT
# whose demos/ links to this one's trains a variant on the same demonstrations (docs/benchmarks.md).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/fomo-eval
OUT=${OUT:-runs/train-cpu}
SUITE=${SUITE:-libero-object}
EPISODES=${EPISODES:-10}
STEPS=${STEPS:-15000}
BATCH=${BATCH:-8}
LR=${LR:-3e-4}
TRIALS=${TRIALS:-10}
WORKERS=${WORKERS:-2}
UNTIL=${UNTIL:-eval}
objective=()
[ -n "${FORESIGHT:-}" ] && objective=(--foresight "$FORESIGHT")
mkdir -p "$OUT/logs"
log() { printf '[train-cpu %s] %s\n' "$(date +%H:%M:%S)" "$*" | tee -a "$OUT/logs/recipe.log"; }
[ -x "$BIN" ] || bash scripts/setup.sh
# GNU time's report (wall time, peak memory) in each stage's log, where Debian's `time` is installed.
timed() { if [ -x /usr/bin/time ]; then /usr/bin/time -v "$@"; else "$@"; fi; }

log "1/3 demonstrations: $SUITE, $EPISODES drawn scenes per task -> $OUT/demos"
timed "$BIN" demos "$SUITE" --scenes drawn --episodes "$EPISODES" --image-size 256x256 --workers "$WORKERS" \
  --out "$OUT/demos" >>"$OUT/logs/demos.log" 2>&1 || log "   demos exited with $? (3: some episodes ended in an error; see logs/demos.log)"
log "   $(grep -m1 'expert episodes saved' "$OUT/logs/demos.log" || tail -n 1 "$OUT/logs/demos.log")"
[ "$UNTIL" = demos ] && exit 0

resume=()
[ -f "$OUT/ckpt/train/state.json" ] && resume=(--resume)
log "2/3 training the CPU preset: $STEPS steps of $BATCH ${objective[*]} ${resume[*]} -> $OUT/ckpt"
# Two threads: 0.15 s a step at batch 8 against 0.18 s with one (docs/benchmarks.md, "Training").
OMP_NUM_THREADS=${OMP_NUM_THREADS:-2} timed "$BIN" policy train --data "$OUT/demos" --init harness/fomovla/presets/cpu.json \
  --out "$OUT/ckpt" --steps "$STEPS" --batch "$BATCH" --lr "$LR" --save-every 500 --seed 0 "${objective[@]}" "${resume[@]}" >>"$OUT/logs/train.log" 2>&1
log "   $(grep -m1 '^trained' "$OUT/logs/train.log" || tail -n 1 "$OUT/logs/train.log")"
[ "$UNTIL" = train ] && exit 0

eval_dir="$OUT/eval-$SUITE"
log "3/3 evaluating on the official init states: $TRIALS trials per task -> $eval_dir"
if [ -f "$eval_dir/run.json" ]; then
  "$BIN" run --resume "$eval_dir" >>"$OUT/logs/eval.log" 2>&1 || true
else
  "$BIN" run "$SUITE" --policy "fomovla:$OUT/ckpt" --trials "$TRIALS" --workers "$WORKERS" --out "$eval_dir" >>"$OUT/logs/eval.log" 2>&1 || true
fi
log "   $(grep -m1 -i 'overall' "$OUT/logs/eval.log" || tail -n 1 "$OUT/logs/eval.log")"
