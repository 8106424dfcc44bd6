"""Writes bridge_py/requirements.lock: every package of the worker environment, resolved from
bridge_py/requirements.txt, pinned to one version with the sha256 of the archive pip would install.
scripts/setup.sh installs from the lock with --require-hashes, so two machines set up a month apart
get the same bytes; the worker reports any installed package that differs from it (`fomo-eval
doctor`, run.json `simulator.lock_drift`).

Run it after changing requirements.txt, with the Python the worker uses (3.11 here):
    python3 scripts/lock_worker_env.py
It resolves in a scratch virtualenv (`pip install --dry-run --ignore-installed --report`), so
nothing is installed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REQUIREMENTS = os.path.join(ROOT, "bridge_py", "requirements.txt")
LOCK = os.path.join(ROOT, "bridge_py", "requirements.lock")


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="fomo-lock-") as tmp:
        venv = os.path.join(tmp, "venv")
        subprocess.run([sys.executable, "-m", "venv", venv], check=True)
        pip = os.path.join(venv, "bin", "pip")
        report = os.path.join(tmp, "report.json")
        subprocess.run([pip, "install", "-q", "--dry-run", "--ignore-installed", "--report", report, "-r", REQUIREMENTS], check=True)
        with open(report, encoding="utf-8") as f:
            resolved = json.load(f)["install"]
    lines = []
    for item in sorted(resolved, key=lambda i: i["metadata"]["name"].lower()):
        name, version = item["metadata"]["name"], item["metadata"]["version"]
        digest = item["download_info"].get("archive_info", {}).get("hashes", {}).get("sha256")
        if not digest:
            print(f"{name} {version}: pip reported no sha256 for {item['download_info'].get('url')}", file=sys.stderr)
            return 1
        lines.append(f"{name}=={version} \\\n    --hash=sha256:{digest}")
    py = f"{sys.version_info.major}.{sys.version_info.minor}"
    header = (
        "# The worker environment, every package pinned with its archive's sha256.\n"
        f"# Generated from requirements.txt by scripts/lock_worker_env.py (Python {py}, {sys.platform}); do not edit.\n"
    )
    with open(LOCK, "w", encoding="utf-8") as f:
        f.write(header + "\n".join(lines) + "\n")
    print(f"wrote {LOCK}: {len(lines)} packages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
