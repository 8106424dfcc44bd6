"""Benchmark: what does the harness cost on top of a plain simulator loop, and how does it scale?

Runs, on the same task with the same actions (the zero policy: no motion, gripper open):
  (a) a plain in-process Python loop over the LIBERO env, doing what fomo-eval's worker and
      orchestrator do together: rebuild + seed + reset + init state, 10 warm-up steps, then the
      policy steps, rendering both cameras after every 8-action chunk, rotating 180° and resizing
      to 224 (PIL bilinear);
  (b) `fomo-eval run` with 1 worker;
  (c) `fomo-eval run` with 2 workers.
Prints per-step times, the overhead of (b) over (a) and the throughput of (c) over (b).

Each configuration runs as a fresh process, interleaved over --rounds rounds (timings on a shared
2-core machine drift by several percent); medians are reported. (b1) is (b) with the rasterizer
limited to one thread, the per-process work each of (c)'s two workers gets.

Usage: .venv/bin/python scripts/bench_overhead.py [--episodes 4] [--rounds 3] [--suite libero_spatial --task 0]
(`make bench` runs it with the defaults.)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "bridge_py"))
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("LIBERO_CONFIG_PATH", os.path.join(sys.prefix, "fomo-config", "libero"))

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from fomo_bridge.libero_env import LiberoTask  # noqa: E402

SUITE_NAMES = {"libero_spatial": ("libero-spatial", 220), "libero_object": ("libero-object", 280),
               "libero_goal": ("libero-goal", 300), "libero_10": ("libero-10", 520)}
CAMERAS = ["agentview", "robot0_eye_in_hand"]
NOOP = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]
CHUNK = 8


def plain_loop(suite: str, task_index: int, episodes: int, max_steps: int, seed: int) -> dict:
    task = LiberoTask(suite, task_index, CAMERAS, 256, 256, horizon=10 + max_steps + 1)
    steps = 0
    start = time.perf_counter()
    for trial in range(episodes):
        task.reset(trial, seed)
        task.step(np.array([NOOP] * 10))
        frames = [task.render(c) for c in CAMERAS]
        done, t = False, 0
        while t < max_steps and not done:
            for f in frames:  # what a client does with each observation
                Image.fromarray(np.ascontiguousarray(f[::-1, ::-1])).resize((224, 224), Image.BILINEAR)
            k = min(CHUNK, max_steps - t)
            r = task.step(np.array([NOOP] * k))
            frames = [task.render(c) for c in CAMERAS]
            t += r.executed
            done = r.done
        steps += t
    wall = time.perf_counter() - start
    task.close()
    return {"wall_s": wall, "episodes": episodes, "policy_steps": steps}


def harness(suite: str, task_index: int, episodes: int, workers: int, seed: int, lp_threads: int | None) -> dict:
    out = tempfile.mkdtemp(prefix="fomo-bench-")
    shutil.rmtree(out)
    cmd = [os.path.join(ROOT, "target/release/fomo-eval"), "run", SUITE_NAMES[suite][0], "--tasks", str(task_index),
           "--trials", str(episodes), "--policy", "zero", "--workers", str(workers), "--seed", str(seed), "--out", out]
    env = dict(os.environ)
    env.pop("LP_NUM_THREADS", None)
    if lp_threads is not None:
        env["LP_NUM_THREADS"] = str(lp_threads)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - start
    with open(os.path.join(out, "episodes.jsonl")) as f:
        records = [json.loads(line) for line in f]
    shutil.rmtree(out)
    return {"wall_s": wall, "episodes": len(records), "policy_steps": sum(r["steps"] for r in records)}


def plain_subprocess(args) -> dict:
    """The plain loop in a fresh process of its own, like each fomo-eval run."""
    cmd = [sys.executable, os.path.abspath(__file__), "--plain-only", "--suite", args.suite, "--task", str(args.task),
           "--episodes", str(args.episodes), "--seed", str(args.seed)]
    env = dict(os.environ)
    env["LP_NUM_THREADS"] = str(os.cpu_count() or 1)  # what fomo-eval gives a single worker
    start = time.perf_counter()
    res = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    inner = json.loads(res.stdout.strip().splitlines()[-1])
    return {"wall_s": wall, "episodes": inner["episodes"], "policy_steps": inner["policy_steps"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_spatial", choices=sorted(SUITE_NAMES))
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=4, help="use a multiple of 2, or the 2-worker run idles at the end")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved repetitions; medians are reported")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--plain-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    max_steps = SUITE_NAMES[args.suite][1]
    if args.plain_only:
        print(json.dumps(plain_loop(args.suite, args.task, args.episodes, max_steps, args.seed)))
        return

    cores = os.cpu_count() or 1
    runs = {
        "(a) plain Python loop": lambda: plain_subprocess(args),
        "(b) fomo-eval, 1 worker": lambda: harness(args.suite, args.task, args.episodes, 1, args.seed, None),
        "(b1) fomo-eval, 1 worker, LP_NUM_THREADS=1": lambda: harness(args.suite, args.task, args.episodes, 1, args.seed, 1),
        "(c) fomo-eval, 2 workers": lambda: harness(args.suite, args.task, args.episodes, 2, args.seed, None),
    }
    results: dict[str, list[dict]] = {k: [] for k in runs}
    for r in range(args.rounds):
        for name, fn in runs.items():
            results[name].append(fn())
            print(f"round {r + 1}: {name}: {results[name][-1]['wall_s']:.1f} s", file=sys.stderr, flush=True)
    med = {k: statistics.median(x["wall_s"] for x in v) for k, v in results.items()}
    steps = results["(a) plain Python loop"][0]["policy_steps"]
    print(f"task {args.suite}/{args.task}, {args.episodes} episodes x {max_steps} steps, zero policy, 2 cameras 256x256, "
          f"{cores} cores, median of {args.rounds} interleaved rounds (whole processes, start-up included)")
    print("| run | wall s (median) | all rounds | ms per policy step |")
    print("|---|---:|---|---:|")
    for name, v in results.items():
        rounds = ", ".join(f"{x['wall_s']:.1f}" for x in v)
        print(f"| {name} | {med[name]:.1f} | {rounds} | {1000 * med[name] / steps:.1f} |")
    a, b, b1, c = (med[k] for k in runs)
    print(f"\noverhead of (b) over (a): {100 * (b / a - 1):+.2f}% per policy step")
    print(f"throughput of (c) over (b): {b / c:.2f}x; over (b1): {b1 / c:.2f}x")


if __name__ == "__main__":
    main()
