"""fomo_eval in a virtualenv of its own with only numpy, pytest and the package (`.venv-pyapi`,
made by `scripts/setup.sh --with-test-packages`): real evaluations by the real binary and workers.

The demonstrated actions are made by the binary (`fomo-eval demos`) and read from its HDF5 file by
the worker's Python (which has h5py): the package itself needs neither."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import fomo_eval

ROOT = Path(__file__).resolve().parents[2]
BIN = ROOT / "target" / "release" / "fomo-eval"
WORKER_PYTHON = ROOT / ".venv" / "bin" / "python"


@pytest.fixture(scope="module")
def demo_actions(tmp_path_factory: pytest.TempPathFactory) -> np.ndarray:
    """The expert's actions on libero_object task 0, init state 0 (what `run` trial 0 starts from)."""
    out = tmp_path_factory.mktemp("demos")
    subprocess.run([str(BIN), "demos", "libero-object", "--tasks", "0", "--episodes", "1", "--out", str(out / "d")],
                   check=True, capture_output=True, timeout=600)
    (h5,) = (out / "d").rglob("*.hdf5")
    npy = out / "actions.npy"
    read = f"import h5py, numpy; numpy.save({str(npy)!r}, h5py.File({str(h5)!r})['data/demo_0/actions'][()])"
    subprocess.run([str(WORKER_PYTHON), "-c", read], check=True, timeout=120)
    return np.load(npy)


def replay(actions: np.ndarray) -> fomo_eval.PolicyFn:
    """A numpy policy that plays the demonstration back, one action per call (one worker, one episode)."""
    step = [0]

    def policy(batch: fomo_eval.Batch) -> np.ndarray:
        assert batch["images"]["agentview"].dtype == np.uint8 and batch["state"].shape == (1, 8)
        a = actions[min(step[0], len(actions) - 1)]
        step[0] += 1
        return a[None]

    return policy


def test_replaying_the_experts_demonstration_succeeds(demo_actions: np.ndarray, tmp_path: Path) -> None:
    """The conventions round-trip: actions in LIBERO's env convention, executed one per request,
    from the scene the demonstration started in, reach the goal in as many steps."""
    events: list[dict] = []
    r = fomo_eval.evaluate(replay(demo_actions), "libero-object", tasks="0", trials=1, workers=1, out=tmp_path / "run",
                           image_size=(128, 128), cameras=["agentview"], on_event=events.append, progress=False)
    assert r.status == "completed" and r.exit_code == 0
    assert (r.overall.successes, r.overall.n) == (1, 1), r.episodes
    assert r.episodes[0]["steps"] == len(demo_actions)
    assert r.suites["libero_object"].success_rate == 1.0 and r.tasks[0].task_index == 0
    assert [e["event"] for e in events][0] == "run_started" and events[-1]["event"] == "run_finished"
    # The served conventions are the run's recorded preset.
    preset = json.loads((tmp_path / "run" / "run.json").read_text())["policy_details"]["preset"]
    assert preset["image_size"] == [128, 128] and preset["gripper"] == "as_is" and preset["replan_every"] == 1


def test_errors_inside_the_callable_fail_their_episodes_and_the_run_finishes(tmp_path: Path) -> None:
    calls = [0]

    def policy(batch: fomo_eval.Batch) -> np.ndarray:
        calls[0] += 1
        if calls[0] == 2:
            raise RuntimeError("a bug in the policy")
        return np.zeros((len(batch["instruction"]), 7))

    r = fomo_eval.evaluate(policy, "libero-goal", tasks="0", trials=2, max_steps=3, workers=1, out=tmp_path / "run", progress=False)
    assert r.status == "completed" and r.exit_code == 3
    outcomes = sorted(e["outcome"] for e in r.episodes)
    assert outcomes == ["error", "failure"], r.episodes
    err = next(e for e in r.episodes if e["outcome"] == "error")
    assert "answered \"error\"" in err["error"]


def test_a_callable_returning_the_wrong_batch_fails_its_episode(tmp_path: Path) -> None:
    r = fomo_eval.evaluate(lambda batch: np.zeros((5, 7)), "libero-goal", tasks="0", trials=1, max_steps=2, out=tmp_path / "run",
                           progress=False)
    assert [e["outcome"] for e in r.episodes] == ["error"]


def workers() -> set[int]:
    """Pids of the simulator workers running now."""
    ps = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True).stdout
    return {int(line.split()[0]) for line in ps.splitlines() if "fomo_bridge" in line}


def test_ctrl_c_stops_the_run_leaves_no_worker_and_resume_finishes_it(tmp_path: Path) -> None:
    """A script evaluating in the foreground gets SIGINT (as from a terminal) after its first
    episode: it raises KeyboardInterrupt, no simulator worker of that run is left, and the run
    resumes from the journal with every episode once."""
    run = tmp_path / "run"
    script = tmp_path / "eval.py"
    # Python's own Ctrl-C handler, as an interactive session has it: a test run started in the
    # background (`make test &`) inherits SIGINT ignored, and Python then installs none.
    script.write_text(textwrap.dedent(f"""
        import signal
        signal.signal(signal.SIGINT, signal.default_int_handler)
        import numpy as np, fomo_eval
        def first(event):
            if event.get("event") == "episode_finished":
                print("FIRST", flush=True)
        try:
            fomo_eval.evaluate(lambda b: np.zeros((len(b["instruction"]), 7)), "libero-goal", tasks="0", trials=4,
                               max_steps=6, workers=1, out={str(run)!r}, on_event=first, progress=False)
        except KeyboardInterrupt:
            print("INTERRUPTED", flush=True)
    """))
    before = workers()
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "FIRST"
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert "INTERRUPTED" in out
    time.sleep(1)
    assert workers() <= before, "a simulator worker of the interrupted run is still running"
    manifest = json.loads((run / "run.json").read_text())
    assert manifest["status"] == "interrupted"
    done = len((run / "episodes.jsonl").read_text().splitlines())
    assert 1 <= done < 4
    r = fomo_eval.evaluate(lambda b: np.zeros((len(b["instruction"]), 7)), out=run, resume=True, progress=False)
    assert r.status == "completed"
    assert sorted(e["trial"] for e in r.episodes) == [0, 1, 2, 3]


def test_a_binary_of_another_version_is_refused_in_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    other = tmp_path / "fomo-eval"
    other.write_text("#!/bin/sh\necho 'fomo-eval 9.9.9'\n")
    other.chmod(0o755)
    with pytest.raises(fomo_eval.FomoEvalError, match=r"is fomo-eval 9\.9\.9; this fomo_eval package is "):
        fomo_eval.find_binary(other)
    # Nothing named: the release build of the checkout the package was installed from.
    monkeypatch.delenv("FOMO_EVAL_BIN", raising=False)
    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    assert fomo_eval.find_binary() == BIN


def test_run_options_become_flags() -> None:
    flags = fomo_eval._flags({"max_steps": 50, "zero_shot": True, "strict": False, "families": ["Camera", "Robot"], "seed": None})
    assert flags == ["--max-steps", "50", "--zero-shot", "--families", "Camera", "--families", "Robot"]


def test_the_docs_first_example_runs_as_written(tmp_path: Path) -> None:
    doc = (ROOT / "docs" / "python.md").read_text()
    code = doc.split("```python\n", 1)[1].split("```", 1)[0]
    script = tmp_path / "example.py"
    script.write_text(code)
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    words = out.stdout.split()  # rate, interval, run directory
    assert words[0] == "0.0%" and Path(words[-1], "results.json").exists(), out.stdout
