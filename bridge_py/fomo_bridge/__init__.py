"""Simulator worker for fomo-eval.

The worker owns one simulator environment at a time and answers requests from the
Rust orchestrator over ZeroMQ. It holds no evaluation logic: budgets, warm-up, seeds
and scoring are decided in Rust; the worker only builds, resets, steps and renders.
See docs/protocol.md for the wire format.
"""

PROTOCOL_VERSION = 11
WORKER_VERSION = "0.1.0"
