# The two commands of the README: `make run` (set up everything, then the main job) and `make test`.
BIN := target/release/fomo-eval

.PHONY: setup run test bench

setup:
	bash scripts/setup.sh

DEMO := runs/demo-fomovla

# Main job: the official LIBERO-Spatial protocol (full 220-step budget) on all ten tasks, one trial
# each, on two workers, with the native FoMoVLA policy loaded from a DEMO checkpoint whose weights are
# RANDOM (written by `fomo-eval policy init-demo`; expect 0% success) until a trained one exists.
run: setup
	test -f $(DEMO)/model.safetensors || $(BIN) policy init-demo $(DEMO)
	$(BIN) run libero-spatial --trials 1 --policy fomovla:$(DEMO) --workers 2 --out runs/main-$$(date +%Y%m%d-%H%M%S)

test: setup
	cargo test --release --locked
	.venv/bin/python -m pytest -q bridge_py/tests

bench: setup
	.venv/bin/python scripts/bench_overhead.py
