"""Benchmark: what does the harness cost on top of a plain simulator loop, and how does it scale?

Runs, on the same task with the same actions (the zero policy: no motion, gripper open):
  (a) a plain in-process Python loop over the LIBERO env, doing what fomo-eval's worker and
      orchestrator do together: rebuild + seed + reset + init state, 10 warm-up steps, then the
      policy steps, rendering both cameras after every 8-action chunk, rotating 180° and resizing
      to 224 (PIL bilinear);
  (b) `fomo-eval run` with 1 worker;
  (c) `fomo-eval run` with 2 workers.
Prints per-step times, the overhead of (b) over (a) and the throughput of (c) over (b).

Usage: .venv/bin/python scripts/bench_overhead.py [--episodes 4] [--suite libero_spatial --task 0]
(`make bench` runs it with the defaults.)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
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


def harness(suite: str, task_index: int, episodes: int, workers: int, seed: int) -> dict:
    out = tempfile.mkdtemp(prefix="fomo-bench-")
    shutil.rmtree(out)
    cmd = [os.path.join(ROOT, "target/release/fomo-eval"), "run", SUITE_NAMES[suite][0], "--tasks", str(task_index),
           "--trials", str(episodes), "--policy", "zero", "--workers", str(workers), "--seed", str(seed), "--out", out]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    with open(os.path.join(out, "episodes.jsonl")) as f:
        records = [json.loads(line) for line in f]
    shutil.rmtree(out)
    return {"wall_s": wall, "episodes": len(records), "policy_steps": sum(r["steps"] for r in records),
            "episode_wall_s": sum(r["wall_s"] for r in records)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_spatial", choices=sorted(SUITE_NAMES))
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    max_steps = SUITE_NAMES[args.suite][1]

    a = plain_loop(args.suite, args.task, args.episodes, max_steps, args.seed)
    b = harness(args.suite, args.task, args.episodes, 1, args.seed)
    c = harness(args.suite, args.task, args.episodes, 2, args.seed)
    per_step = lambda r: r["wall_s"] / r["policy_steps"]  # noqa: E731
    print(f"task {args.suite}/{args.task}, {args.episodes} episodes x {max_steps} steps, zero policy, 2 cameras 256x256")
    print("| run | wall s | policy steps | ms per policy step |")
    print("|---|---:|---:|---:|")
    for name, r in (("(a) plain Python loop", a), ("(b) fomo-eval, 1 worker", b), ("(c) fomo-eval, 2 workers", c)):
        print(f"| {name} | {r['wall_s']:.1f} | {r['policy_steps']} | {1000 * per_step(r):.1f} |")
    print(f"overhead of (b) over (a): {100 * (per_step(b) / per_step(a) - 1):+.2f}% per step "
          f"(whole process incl. startup; inside episodes: {100 * (b['episode_wall_s'] / a['wall_s'] - 1):+.2f}%)")
    print(f"throughput of (c) over (b): {b['wall_s'] / c['wall_s']:.2f}x")


if __name__ == "__main__":
    main()
