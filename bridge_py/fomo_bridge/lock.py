"""How the installed worker environment differs from bridge_py/requirements.lock (written by
scripts/lock_worker_env.py, installed by scripts/setup.sh with --require-hashes). An empty list means
every locked package is installed at its locked version."""

from __future__ import annotations

import os
import re
from importlib.metadata import PackageNotFoundError, version

LOCK_FILE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "requirements.lock")
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\]+)")


def locked(path: str = LOCK_FILE) -> dict[str, str]:
    pins: dict[str, str] = {}
    with open(path, encoding="utf-8") as f:
        for line in f:
            m = _PIN.match(line.strip())
            if m:
                pins[m.group(1)] = m.group(2)
    return pins


def drift(path: str = LOCK_FILE) -> list[str]:
    """One line per locked package that is missing or at another version; ["no lock file"] when
    the checkout has none."""
    if not os.path.exists(path):
        return [f"no lock file at {path}"]
    out = []
    for name, want in sorted(locked(path).items()):
        try:
            have = version(name)
        except PackageNotFoundError:
            out.append(f"{name}: locked {want}, not installed")
            continue
        if have != want:
            out.append(f"{name}: locked {want}, installed {have}")
    return out
