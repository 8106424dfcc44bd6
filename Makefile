# The two commands of the README: `make run` (set up everything, then the main job) and `make test`.
BIN := target/release/fomo-eval

.PHONY: setup run test bench

setup:
	bash scripts/setup.sh

# Main job: the official LIBERO-Spatial protocol (full 220-step budget, both cameras) on all ten tasks,
# one trial each, with the built-in random policy, on two workers (~3 min on 2 cores).
run: setup
	$(BIN) run libero-spatial --trials 1 --policy random:0 --workers 2 --out runs/main-$$(date +%Y%m%d-%H%M%S)

test: setup
	cargo test --release --locked
	.venv/bin/python -m pytest -q bridge_py/tests

bench: setup
	.venv/bin/python scripts/bench_overhead.py
