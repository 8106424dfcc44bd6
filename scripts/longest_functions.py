#!/usr/bin/env python3
"""The longest Rust functions of the workspace (docs/architecture.md, "Function sizes"): a function
runs from its `fn` line to the first line after it that closes at the same indentation. Tests and
vendored crates are left out. Usage: scripts/longest_functions.py [N] [ROOT]"""
import re
import sys
from pathlib import Path

FN = re.compile(r"^(\s*)(pub(\([a-z]+\))? )?(async )?fn (\w+)")


def functions(path: Path):
    lines = path.read_text().splitlines()
    in_tests = False
    for i, line in enumerate(lines):
        if re.match(r"^\s*mod \w*tests\s*\{", line):
            in_tests = True
        m = FN.match(line)
        if not m or in_tests:
            continue
        indent = m.group(1)
        for j in range(i, len(lines)):
            if lines[j] == indent + "}" or (j == i and line.rstrip().endswith("}")):
                yield m.group(5), j - i + 1, i + 1
                break


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    root = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parent.parent / "harness"
    found = []
    for path in root.rglob("*.rs"):
        if "vendor" in path.parts or "target" in path.parts or path.name == "tests.rs":
            continue
        for name, length, line in functions(path):
            found.append((length, f"{path.relative_to(root)}:{line}", name))
    for length, where, name in sorted(found, reverse=True)[:n]:
        print(f"{length:5}  {name:<32} {where}")


main()
