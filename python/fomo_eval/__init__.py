"""fomo-eval from Python: evaluate a policy callable, e.g. inside a training loop.

    import fomo_eval

    def policy(batch):            # {"images": {camera: uint8 [B, H, W, 3]}, "state": [B, 8], "instruction": [...]}
        return np.zeros((len(batch["instruction"]), 7))   # [B, 7] or a chunk [B, T, 7]

    results = fomo_eval.evaluate(policy, suite="libero-spatial", trials=5, workers=2)
    print(results.success_rate, results.run_dir)

The callable is served on 127.0.0.1 (`_server.py`) and the fomo-eval binary runs the evaluation
against it (`fomo-eval run SUITE --policy openvla+http://127.0.0.1:PORT`), with its JSON event
stream read for progress. Every `run` option is reachable as a keyword (`max_steps=50` is
`--max-steps 50`, `families=["Camera", "Robot"]` is `--families Camera --families Robot`,
`zero_shot=True` is `--zero-shot`). Conventions (what the callable sees and returns) are explicit
arguments, recorded in the run's run.json like any policy preset: see docs/python.md.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import tempfile
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ._results import Rate, Results, TaskResult, read_results
from ._server import Batch, PolicyFn, PolicyServer

__version__ = "0.1.0"
__all__ = ["evaluate", "start", "Evaluation", "Results", "Rate", "TaskResult", "Batch", "PolicyFn", "FomoEvalError", "find_binary"]

# The worker's camera names; the batch's image dict is keyed by them.
CAMERAS = ("agentview", "robot0_eye_in_hand")
STATE = ("eef_pos", "eef_axis_angle", "gripper_qpos")


class FomoEvalError(RuntimeError):
    """The binary refused the evaluation or could not run it (the message says what and why)."""


def find_binary(binary: str | os.PathLike | None = None) -> Path:
    """The fomo-eval binary: `binary`, else $FOMO_EVAL_BIN, else `fomo-eval` on PATH, else the
    release build of the checkout this package was imported from. Its version must be this
    package's."""
    here = Path(__file__).resolve().parents[2] / "target" / "release" / "fomo-eval"
    candidates = [binary, os.environ.get("FOMO_EVAL_BIN"), shutil.which("fomo-eval"), here if here.exists() else None]
    found = next((Path(c) for c in candidates if c), None)
    if found is None:
        raise FomoEvalError("no fomo-eval binary: put it on PATH, set FOMO_EVAL_BIN, or build the checkout (make setup)")
    try:
        out = subprocess.run([str(found), "--version"], capture_output=True, text=True, timeout=60, check=True).stdout
    except (OSError, subprocess.SubprocessError) as exc:
        raise FomoEvalError(f"{found} does not run: {exc}") from exc
    version = out.split()[-1] if out.split() else "?"
    if version != __version__:
        raise FomoEvalError(f"{found} is fomo-eval {version}; this fomo_eval package is {__version__}: "
                            "install the package of that binary's checkout (pip install CHECKOUT/python)")
    return found


def _flags(options: dict[str, Any]) -> list[str]:
    """`run` keywords to flags: name_with_underscores -> --name-with-underscores; True -> the
    flag alone, False/None -> nothing, a list -> the flag once per item."""
    out: list[str] = []
    for key, value in options.items():
        flag = "--" + key.replace("_", "-")
        if value is None or value is False:
            continue
        if value is True:
            out.append(flag)
        elif isinstance(value, (list, tuple)):
            for v in value:
                out += [flag, str(v)]
        else:
            out += [flag, str(value)]
    return out


def _preset(cameras: Sequence[str], image_size: tuple[int, int], resize: str, state: Sequence[str], replan_every: int,
            gripper: str, action_dim: int) -> str:
    """The --policy-config of the served callable (TOML): what the binary sends and how it turns
    the answer into env actions."""
    cams = ", ".join(f'["{c}", "{c}"]' for c in cameras)
    parts = ", ".join(f'"{p}"' for p in state)
    return (
        f"cameras = [{cams}]\nimage_size = [{image_size[0]}, {image_size[1]}]\nresize = \"{resize}\"\n"
        f"state_key = \"state\"\nstate = [{parts}]\nreplan_every = {replan_every}\naction_dim = {action_dim}\n"
        f"gripper = \"{gripper}\"\n[openvla]\nunnorm_key = \"\"\ncenter_crop = false\n"
    )


class Evaluation:
    """A running evaluation (from `start`): keep training, then `result()`."""

    def __init__(self, server: PolicyServer, proc: subprocess.Popen, run_dir: Path, stderr_path: Path, tmp: tempfile.TemporaryDirectory,
                 progress: bool, on_event: Callable[[dict[str, Any]], None] | None) -> None:
        self.server, self.proc, self.run_dir = server, proc, run_dir
        self._stderr_path, self._tmp = stderr_path, tmp
        self._progress, self._on_event = progress, on_event
        self._done = threading.Event()
        self._exit: int | None = None
        self._reader = threading.Thread(target=self._read_events, daemon=True)
        self._reader.start()

    def _read_events(self) -> None:
        bar = None
        try:
            assert self.proc.stdout is not None
            for line in self.proc.stdout:
                try:
                    event = json.loads(line)
                except ValueError:
                    continue
                if self._on_event is not None:
                    self._on_event(event)
                bar = self._show(bar, event)
            self._exit = self.proc.wait()
        finally:
            if bar is not None:
                bar.close()
            self.server.close()
            self._done.set()

    def _show(self, bar: Any, event: dict[str, Any]) -> Any:
        if not self._progress:
            return bar
        if event.get("event") == "run_started":
            try:
                from tqdm.auto import tqdm
            except ImportError:
                return None
            return tqdm(total=int(event["planned"]) - int(event.get("already_finished", 0)), desc="fomo-eval", unit="episode")
        if bar is not None and event.get("event") == "episode_finished":
            bar.update(1)
            rec = event.get("record", {})
            bar.set_postfix_str(f"{rec.get('suite', '')} task {rec.get('task_index', '')}: {rec.get('outcome', '')}")
        return bar

    def done(self) -> bool:
        return self._done.is_set()

    def cancel(self, wait_s: float = 60.0) -> None:
        """Interrupts the run as Ctrl-C does (finished episodes stay journaled; `--resume` goes on)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self._done.wait(timeout=wait_s)

    def result(self, timeout: float | None = None) -> Results:
        """Waits for the run; its results, or FomoEvalError when the binary refused or failed."""
        try:
            if not self._done.wait(timeout):
                raise TimeoutError(f"the evaluation in {self.run_dir} is still running")
        except KeyboardInterrupt:
            self.cancel()
            raise
        code = self._exit if self._exit is not None else -1
        try:
            # 0: done; 3: done, some episodes ended in an error (they are in `episodes`).
            if code in (0, 3):
                return read_results(self.run_dir, code)
            tail = self._stderr_path.read_text(errors="replace").strip().splitlines()[-12:]
            raise FomoEvalError(f"fomo-eval exited with {code}:\n" + "\n".join(tail))
        finally:
            self._tmp.cleanup()


def start(policy: PolicyFn, suite: str = "libero-spatial", *, out: str | os.PathLike | None = None,
          cameras: Sequence[str] = CAMERAS, image_size: tuple[int, int] = (256, 256), resize: str = "bilinear",
          state: Sequence[str] = STATE, replan_every: int = 1, gripper: str = "as_is", action_dim: int = 7,
          progress: bool = True, on_event: Callable[[dict[str, Any]], None] | None = None,
          binary: str | os.PathLike | None = None, **run_options: Any) -> Evaluation:
    """Starts an evaluation of `policy` and returns at once (see `evaluate` for the arguments)."""
    exe = find_binary(binary)
    tmp = tempfile.TemporaryDirectory(prefix="fomo-eval-py-")
    run_dir = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="fomo-eval-run-")) / "run"
    # Beside the run directory, not in a temporary one: run.json pins the file, and a resumed run
    # reads it again.
    config = run_dir.parent / f"{run_dir.name}.policy.toml"
    resume = bool(run_options.pop("resume", False))
    if resume:
        if run_options:
            raise FomoEvalError(f"resume=True takes the run's own settings; drop {', '.join(sorted(run_options))}")
        # The stored policy names the port the callable was served on; it is served there again.
        stored = json.loads((run_dir / "run.json").read_text())["config"]["policy"]
        server = PolicyServer(policy, list(cameras), port=int(stored.rsplit(":", 1)[1])).start()
        cmd = [str(exe), "run", "--resume", str(run_dir)]
    else:
        config.parent.mkdir(parents=True, exist_ok=True)
        config.write_text(_preset(cameras, image_size, resize, state, replan_every, gripper, action_dim))
        server = PolicyServer(policy, list(cameras)).start()
        cmd = [str(exe), "run", suite, "--policy", f"openvla+{server.url}", "--policy-config", str(config), "--out", str(run_dir)]
    cmd += ["--message-format", "json", *_flags(run_options)]
    stderr_path = Path(tmp.name) / "stderr.log"
    with open(stderr_path, "wb") as err:
        # A session of its own: a Ctrl-C in the terminal reaches Python, which stops the run once.
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, start_new_session=True)
    return Evaluation(server, proc, run_dir, stderr_path, tmp, progress, on_event)


def evaluate(policy: PolicyFn, suite: str = "libero-spatial", **kwargs: Any) -> Results:
    """Evaluates `policy` on `suite` with the fomo-eval binary and returns its results.

    policy: called with a batch {"images": {camera: uint8 [B, H, W, 3]}, "state": float64 [B, 8],
      "instruction": [B strings]}; returns B action chunks ([B, D] or [B, T, D]). An exception fails
      that batch's episodes (the run goes on; `Results.episodes` says which).
    out: the run directory (default: a new temporary one); resume=True continues it (the callable
      is served on the port the run stored). The served preset is written beside it (OUT.policy.toml).
    cameras, image_size, resize, state: what the callable sees (the worker's camera names; the
      policy view's size and filter: nearest | bilinear | bicubic | lanczos | area | tf_jpeg_lanczos3;
      state parts: eef_pos | eef_quat | eef_axis_angle | gripper_qpos | joint_pos).
    replan_every: actions of each chunk executed before the next request; gripper: how the last
      action dimension reaches the env (as_is: already -1 open / +1 close; open01_to_env, ...).
    progress: a tqdm bar if tqdm is installed; on_event: called with every JSON event of the run.
    **run_options: any `fomo-eval run` flag, e.g. tasks="0,1", trials=5, workers=2, max_steps=100.
    """
    evaluation = start(policy, suite, **kwargs)
    return evaluation.result()
