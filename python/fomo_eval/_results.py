"""What an evaluation returns, read from the run directory the binary wrote (results.json,
episodes.jsonl, run.json): typed, with the intervals the binary computed (never recomputed here)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Rate:
    """A cell of the results table: successes of the evaluated episodes (errors not counted) and
    the Wilson 95% interval; `errors_as_failures` counts errored episodes as failures (the reference
    scripts' convention)."""

    n: int
    successes: int
    errors: int
    success_rate: float
    ci95: tuple[float, float]
    errors_as_failures: float
    failures: dict[str, int]

    @staticmethod
    def of(cell: dict[str, Any]) -> Rate:
        return Rate(
            n=int(cell["n"]),
            successes=int(cell["successes"]),
            errors=int(cell.get("errors", 0)),
            success_rate=float(cell["success_rate"]),
            ci95=(float(cell["ci95"][0]), float(cell["ci95"][1])),
            errors_as_failures=float(cell.get("errors_as_failures", {}).get("rate", cell["success_rate"])),
            failures=dict(cell.get("failures", {})),
        )


@dataclass(frozen=True)
class TaskResult:
    suite: str
    task_index: int
    task_name: str
    rate: Rate


@dataclass(frozen=True)
class Results:
    run_dir: Path
    status: str
    exit_code: int
    overall: Rate
    suites: dict[str, Rate]
    tasks: list[TaskResult]
    families: dict[str, Rate]
    episodes: list[dict[str, Any]] = field(repr=False)

    @property
    def success_rate(self) -> float:
        return self.overall.success_rate

    def to_pandas(self) -> Any:  # a pandas.DataFrame
        """The episodes (one journal record a row); needs pandas."""
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError("Results.to_pandas needs pandas: pip install pandas") from exc
        return pd.DataFrame(self.episodes)


def read_results(run_dir: Path, exit_code: int) -> Results:
    data = json.loads((run_dir / "results.json").read_text())
    status = json.loads((run_dir / "run.json").read_text()).get("status", "unknown")
    suites, tasks = {}, []
    for s in data["suites"]:
        suites[s["suite"]] = Rate.of(s)
        tasks += [TaskResult(s["suite"], int(t["task_index"]), t.get("task_name", ""), Rate.of(t)) for t in s.get("tasks", [])]
    # LIBERO-Plus runs: the paper's per-family table (rows of {family, n, successes, ...}).
    families = {str(row["family"]): Rate.of(row) for row in (data.get("families") or {}).get("rows", [])}
    episodes = [json.loads(line) for line in (run_dir / "episodes.jsonl").read_text().splitlines() if line.strip()]
    return Results(run_dir, status, exit_code, Rate.of(data["overall"]), suites, tasks, families, episodes)
