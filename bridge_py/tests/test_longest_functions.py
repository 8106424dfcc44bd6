"""scripts/longest_functions.py, which docs/architecture.md ("Function sizes") quotes: it lists real
functions of the workspace with their lengths, longest first, and leaves tests out."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_it_lists_the_workspaces_longest_functions_longest_first():
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts/longest_functions.py"), "15"], capture_output=True, text=True, check=True
    ).stdout
    rows = [line.split() for line in out.splitlines()]
    assert len(rows) == 15, out
    lengths = [int(r[0]) for r in rows]
    assert lengths == sorted(lengths, reverse=True), out
    for length, name, where in rows:
        path, line = where.rsplit(":", 1)
        source = (ROOT / "harness" / path).read_text().splitlines()
        first = int(line) - 1
        assert f"fn {name}" in source[first], where
        # It ends where its body closes, at the indentation of its `fn` line.
        indent = source[first][: len(source[first]) - len(source[first].lstrip())]
        assert source[first + int(length) - 1] == indent + "}", where
        assert "tests" not in Path(path).parts and not path.endswith("tests.rs"), where
