# The two commands of the README: `make run` (set up everything, then the main job) and `make test`.
BIN := target/release/fomo-eval

.PHONY: setup run test bench train-cpu try-cuda-install

setup:
	bash scripts/setup.sh

# The main job's policy: the FoMoVLA checkpoint committed in the repo, the CPU preset trained by
# `make train-cpu` on expert demonstrations of held-out libero-object scenes (docs/fomovla.md,
# "The committed checkpoint"; its success per suite in docs/benchmarks.md).
CKPT := checkpoints/fomovla-cpu-libero-object
# Upstream's instance -> difficulty table, where the workspace provides one (never required).
CLASSIFICATION := $(wildcard ../shared/data/liberoplus_task_classification.json)

# Main job: LIBERO-Plus zero-shot (docs/liberoplus.md) on a stratified sample of 14 of its libero_object
# instances (CKPT was trained on that suite alone; two per family, the Light and Layout ones and one
# Background one reported unavailable: their assets are not on a registry), official budgets, two workers, with
# the native FoMoVLA policy loaded from CKPT.
run: setup
	$(BIN) run libero-plus --zero-shot --members libero_object --sample 14 --policy fomovla:$(CKPT) --workers 2 \
	  $(if $(CLASSIFICATION),--classification $(CLASSIFICATION)) --out runs/main-$$(date +%Y%m%d-%H%M%S)

# Every test stage timed, with a summary at the end (scripts/test.sh runs the set-up first).
test:
	bash scripts/test.sh

bench: setup
	.venv/bin/python scripts/bench_overhead.py

# Issue #33's CPU recipe (hours): held-out expert demonstrations, `policy train` of the CPU preset,
# evaluation on the official init states; resumable, logs under runs/train-cpu/logs. Run it in the
# background: `nohup make train-cpu >/dev/null 2>&1 &` (scripts/train_cpu.sh lists its knobs).
train-cpu: setup
	bash scripts/train_cpu.sh

# The CUDA libtorch's install path, forced on any machine (GPU or not), with the test suite on it;
# then back to the machine's own variant (scripts/try_cuda_install.sh; QUICK=1 for the FoMoVLA tests).
try-cuda-install:
	bash scripts/try_cuda_install.sh
