#!/usr/bin/env python3
"""Benchmark of sharded runs on a real single-node Slurm (docs/benchmarks.md, "Scale-out").

Runs one plan unsharded (`fomo-eval run --workers W`) and, back to back, as N shards through
`fomo-eval slurm` (--cpus-per-task W/N, so both use the same cores), and prints:
  - per shard: submission -> job start, and submission -> its first finished episode;
  - the unsharded run's start -> first finished episode, for comparison;
  - the wall time of each, from start (submission) to the last episode (to the merged result).

Needs root (scripts/slurm_local.sh starts munged, slurmctld and slurmd).

  .venv/bin/python scripts/bench_slurm.py --shards 2 --workers 2 --tasks 0,1,2,3 --trials 2 --max-steps 40
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BIN = REPO / "target" / "release" / "fomo-eval"


def journal_lines(path: Path) -> int:
    try:
        return sum(1 for line in path.read_text().splitlines() if line.strip())
    except FileNotFoundError:
        return 0


def wait_for(cond, limit: float, poll: float = 0.2) -> float:
    start = time.monotonic()
    while not cond():
        if time.monotonic() - start > limit:
            raise TimeoutError(f"not done after {limit} s")
        time.sleep(poll)
    return time.monotonic()


def scontrol(job: str, env: dict[str, str]) -> dict[str, str]:
    out = subprocess.run(["scontrol", "show", "job", job], env=env, capture_output=True, text=True).stdout
    return dict(w.split("=", 1) for w in out.split() if "=" in w)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero-goal")
    ap.add_argument("--tasks", default="0,1,2,3")
    ap.add_argument("--trials", default="2")
    ap.add_argument("--max-steps", default="40")
    ap.add_argument("--policy", default="random:3")
    ap.add_argument("--shards", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2, help="workers of the unsharded run; each shard gets workers/shards")
    a = ap.parse_args()
    plan = [a.suite, "--tasks", a.tasks, "--trials", a.trials, "--max-steps", a.max_steps, "--policy", a.policy]
    per_shard = max(1, a.workers // a.shards)

    with tempfile.TemporaryDirectory(prefix="bench-slurm-") as tmp:
        tmp_path = Path(tmp)
        state = tmp_path / "slurm-state"
        subprocess.run(["bash", str(REPO / "scripts/slurm_local.sh"), "install"], check=True)
        subprocess.run(["bash", str(REPO / "scripts/slurm_local.sh"), "start", str(state)], check=True, stdout=subprocess.DEVNULL)
        env = dict(os.environ, SLURM_CONF=str(state / "slurm.conf"))
        try:
            full = tmp_path / "full"
            t0 = time.monotonic()
            proc = subprocess.Popen([str(BIN), "run", *plan, "--workers", str(a.workers), "--out", str(full)],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            first_full = wait_for(lambda: journal_lines(full / "episodes.jsonl") > 0, 600) - t0
            proc.wait()
            wall_full = time.monotonic() - t0

            out = tmp_path / "sharded"
            t0 = time.monotonic()
            subprocess.run([str(BIN), "slurm", *plan, "--shards", str(a.shards), "--cpus-per-task", str(per_shard),
                            "--out", str(out)], env=env, check=True, stdout=subprocess.DEVNULL)
            sub = json.loads((out / "slurm/submission.json").read_text())
            firsts: dict[int, float] = {}
            starts: dict[int, float] = {}
            shard_count = a.shards

            def progress() -> bool:
                now = time.monotonic() - t0
                for i in range(shard_count):
                    if i not in starts and scontrol(f"{sub['array_job']}_{i}", env).get("JobState") in ("RUNNING", "COMPLETED"):
                        starts[i] = now
                    if i not in firsts and journal_lines(out / "shards" / str(i) / "episodes.jsonl") > 0:
                        firsts[i] = now
                merge = scontrol(sub["merge_job"], env).get("JobState")
                return merge in ("COMPLETED", "FAILED", "CANCELLED")

            wait_for(progress, 3600, poll=0.2)
            wall_sharded = time.monotonic() - t0
            same = (out / "merged/results.json").read_bytes() == (full / "results.json").read_bytes()
        finally:
            subprocess.run(["bash", str(REPO / "scripts/slurm_local.sh"), "stop", str(state)])

    episodes = len(a.tasks.split(",")) * int(a.trials)
    print(f"plan: {' '.join(plan)} ({episodes} episodes); {a.workers} workers unsharded, {a.shards} shards x {per_shard}")
    print(f"unsharded: first episode after {first_full:.1f} s, done after {wall_full:.1f} s")
    for i in range(a.shards):
        s, f = starts.get(i), firsts.get(i)
        timing = f"job started {s:.1f} s after submission, first episode {f:.1f} s after submission" if s and f else "-"
        print(f"shard {i}: {timing}")
    print(f"sharded: submission -> merged result {wall_sharded:.1f} s; merged results.json identical to unsharded: {same}")


if __name__ == "__main__":
    main()
