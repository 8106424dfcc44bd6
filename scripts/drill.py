#!/usr/bin/env python3
"""Reliability drill: what a hostile user does to a run, repeated with random timing.

Each drill runs the real binary on a small fixed plan (libero-goal, 2 tasks x 2 trials, 8 steps,
random:5 policy) and checks the one thing that matters: the finished run directory holds every
episode exactly once, and its results.json is byte-identical to an undisturbed run of the plan.

  orchestrator-kill  SIGKILL the orchestrator at a random moment, then --resume (repeated)
  worker-kill        SIGKILL a random worker process mid-run (it is replaced, the episode retried)
  two-writers        a second --resume while the first runs: refused (exit 2), nothing written twice
  tampered-input     --init-states replaced after the run started: the resume is refused (exit 2)
  full-disk          the run's file system (a 2 MB tmpfs; root) filled after a random number of
                     episodes: exit 1, the journal holds whole records only; with room again, --resume
                     finishes the plan
  bad-inputs         out-of-range values (docs/reliability.md): each refused with exit 2, no panic

One line per drill (tries, outcome), then the totals (kills and how many the runs survived,
episodes lost and duplicated, bad inputs refused, panics of any fomo-eval it ran); exit 1 on a
lost, duplicated or silently changed episode, an accepted bad input or a panic.
  python3 scripts/drill.py --kills 2 --no-full-disk   # the small drill `make test` runs
  python3 scripts/drill.py --kills 20         # the full one (docs/reliability.md)
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = ROOT / "target" / "release" / "fomo-eval"
PLAN = ["libero-goal", "--tasks", "2,3", "--trials", "2", "--max-steps", "8", "--policy", "random:5", "--workers", "2"]


# What the drills did and found, for the totals line.
TOTALS = {"kills": 0, "kills_survived": 0, "lost": 0, "duplicated": 0, "bad_inputs": 0, "bad_inputs_refused": 0, "panics": 0}

# Values that must be refused where they become typed (exit 2), never panic, wrap or allocate.
BAD_INPUTS = [
    ["run", "libero-goal", "--connect-timeout", "1e20"],
    ["run", "libero-goal", "--request-timeout", "inf"],
    ["run", "libero-goal", "--shard", "0/99999999999"],
    ["run", "libero-goal", "--trials", "4294967295"],
    ["run", "libero-goal", "--max-steps", "4294967295"],
    ["run", "libero-goal", "--tcp", "::1"],
    ["run", "libero-goal", "--policy", "openpi+ws://nohost"],
    ["run", "libero-goal", "--record", "hologram"],
    ["merge", "/nonexistent", "--expect-shards", "0"],
    ["slurm", "libero-goal", "--shards", "2", "--partition", "x\necho INJECTED", "--dry-run"],
]


def run(args: list[str], timeout: float = 600) -> subprocess.CompletedProcess[str]:
    r = subprocess.run([str(BIN), *args], capture_output=True, text=True, timeout=timeout)
    if "panicked at" in r.stderr or r.returncode in (101, -signal.SIGABRT):
        TOTALS["panics"] += 1
    return r


def journal(d: Path) -> list[dict]:
    p = d / "episodes.jsonl"
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()] if p.exists() else []


def children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def start(d: Path) -> subprocess.Popen[bytes]:
    """The fixed plan into `d`, in the background."""
    return subprocess.Popen([str(BIN), "run", *PLAN, "--out", str(d)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def check(d: Path, reference: bytes) -> str | None:
    """None if the run is whole: 4 episodes, each once, results identical to the reference."""
    keys = [(r["suite"], r["task_index"], r["trial"]) for r in journal(d)]
    TOTALS["duplicated"] += len(keys) - len(set(keys))
    TOTALS["lost"] += max(0, 4 - len(set(keys)))
    if len(keys) != len(set(keys)):
        return f"duplicated episodes: {sorted(keys)}"
    if len(set(keys)) != 4:
        return f"{4 - len(set(keys))} episode(s) lost: {sorted(keys)}"
    if (d / "results.json").read_bytes() != reference:
        return "results.json differs from the undisturbed run"
    return None


def orchestrator_kill(tmp: Path, reference: bytes, tries: int, rng: random.Random) -> str | None:
    for i in range(tries):
        d = tmp / f"kill{i}"
        p = start(d)
        time.sleep(rng.uniform(0.5, 14.0))
        workers = children(p.pid)
        p.send_signal(signal.SIGKILL)
        p.wait()
        TOTALS["kills"] += 1
        deadline = time.time() + 20
        while any(Path(f"/proc/{w}").exists() for w in workers) and time.time() < deadline:
            time.sleep(0.1)
        if any(Path(f"/proc/{w}").exists() for w in workers):
            return f"try {i}: a worker outlived its orchestrator"
        if not (d / "run.json").exists():
            continue  # killed before it wrote anything: nothing to resume
        r = run(["run", "--resume", str(d)])
        if r.returncode != 0:
            return f"try {i}: resume failed ({r.returncode}): {r.stderr[-400:]}"
        if why := check(d, reference):
            return f"try {i}: {why}"
        TOTALS["kills_survived"] += 1
    return None


def worker_kill(tmp: Path, reference: bytes, tries: int, rng: random.Random) -> str | None:
    for i in range(tries):
        d = tmp / f"wkill{i}"
        p = start(d)
        time.sleep(rng.uniform(3.0, 10.0))
        killed = False
        if workers := children(p.pid):
            os.kill(rng.choice(workers), signal.SIGKILL)
            TOTALS["kills"] += 1
            killed = True
        if p.wait(timeout=600) != 0:
            return f"try {i}: the run did not complete after a worker kill (exit {p.returncode})"
        if why := check(d, reference):
            return f"try {i}: {why}"
        TOTALS["kills_survived"] += killed
    return None


def two_writers(tmp: Path, reference: bytes) -> str | None:
    d = tmp / "two"
    p = start(d)
    while not (d / "run.json").exists() and p.poll() is None:
        time.sleep(0.1)
    second = run(["run", "--resume", str(d)])
    p.wait(timeout=600)
    if second.returncode != 2 or "being written by another fomo-eval" not in second.stderr:
        return f"the second writer was not refused ({second.returncode}): {second.stderr[-300:]}"
    return check(d, reference)


def tampered_input(tmp: Path) -> str | None:
    states = tmp / "states.json"
    states.write_text(json.dumps([[0.0] * 79]))
    d = tmp / "tampered"
    first = run(["run", "libero-goal", "--tasks", "2", "--trials", "1", "--max-steps", "2", "--init-states", str(states), "--out", str(d)])
    if first.returncode not in (0, 3):
        return f"the first run failed ({first.returncode}): {first.stderr[-300:]}"
    states.write_text(json.dumps([[0.0] * 79]) + "\n")
    r = run(["run", "--resume", str(d)])
    if r.returncode != 2 or "changed: sha256" not in r.stderr:
        return f"a changed input was not refused ({r.returncode}): {r.stderr[-300:]}"
    return None


def bad_inputs() -> str | None:
    for args in BAD_INPUTS:
        TOTALS["bad_inputs"] += 1
        try:
            r = run(args, timeout=60)
        except subprocess.TimeoutExpired:
            return f"{' '.join(args)!r} was accepted: it ran for a minute"
        if r.returncode != 2 or "panicked" in r.stderr:
            return f"{' '.join(args)!r} was not refused with exit 2 ({r.returncode}): {r.stderr[-300:]}"
        TOTALS["bad_inputs_refused"] += 1
    return None


def full_disk(tmp: Path, reference: bytes, rng: random.Random) -> str | None:
    mnt = tmp / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True).returncode != 0:
        return "SKIP"
    try:
        d = mnt / "run"
        p = start(d)
        after = rng.randint(1, 3)
        while len(journal(d)) < after and p.poll() is None:
            time.sleep(0.1)
        # Unbuffered, so every write meets the full disk itself and closing has nothing to flush.
        with open(mnt / "filler", "wb", buffering=0) as f:
            for block in (65536, 4096, 1):
                try:
                    while f.write(b"\0" * block):
                        pass
                except OSError:
                    pass
            code = p.wait(timeout=600)
        try:
            journal(d)  # every line must parse
        except json.JSONDecodeError as e:
            return f"a damaged journal after the disk filled: {e}"
        if code not in (0, 1):
            return f"exit {code} with a full disk (expected 1, or 0 if it had finished)"
        (mnt / "filler").unlink()
        r = run(["run", "--resume", str(d)])
        if r.returncode != 0:
            return f"the resume with room again failed ({r.returncode}): {r.stderr[-300:]}"
        return check(d, reference)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kills", type=int, default=2, help="orchestrator kills (and half as many worker kills)")
    ap.add_argument("--seed", type=int, default=int(time.time()), help="for the kill times [default: now]")
    ap.add_argument("--no-full-disk", action="store_true",
                    help="leave out the full-disk drill (make test does: tests/e2e.rs has the same fault)")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    tmp = Path(tempfile.mkdtemp(prefix="fomo-drill-"))
    t0 = time.time()
    ref = run(["run", *PLAN, "--out", str(tmp / "reference")])
    if ref.returncode != 0:
        print(f"the undisturbed run failed ({ref.returncode}): {ref.stderr[-400:]}")
        return 1
    reference = (tmp / "reference" / "results.json").read_bytes()
    failed = False
    drills = [
        ("orchestrator-kill", args.kills, lambda: orchestrator_kill(tmp, reference, args.kills, rng)),
        ("worker-kill", max(1, args.kills // 2), lambda: worker_kill(tmp, reference, max(1, args.kills // 2), rng)),
        ("two-writers", 1, lambda: two_writers(tmp, reference)),
        ("tampered-input", 1, lambda: tampered_input(tmp)),
        ("bad-inputs", len(BAD_INPUTS), bad_inputs),
    ]
    if not args.no_full_disk:
        drills.append(("full-disk", 1, lambda: full_disk(tmp, reference, rng)))
    for name, tries, drill in drills:
        start = time.time()
        why = drill()
        if why == "SKIP":
            print(f"{name:<18} skipped: mounting a tmpfs needs root", flush=True)
            continue
        failed |= why is not None
        print(f"{name:<18} tries {tries:<3} {'ok' if why is None else 'FAILED: ' + why}  ({time.time() - start:.0f} s)", flush=True)
    t = TOTALS
    print(
        f"totals: {t['kills']} kills, {t['kills_survived']} survived; {t['lost']} episodes lost, "
        f"{t['duplicated']} duplicated; {t['bad_inputs_refused']} of {t['bad_inputs']} bad inputs refused; {t['panics']} panics"
    )
    failed |= t["panics"] > 0
    print(f"seed {args.seed}, {time.time() - t0:.0f} s in all")
    shutil.rmtree(tmp, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
