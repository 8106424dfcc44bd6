"""Make sure a worker never outlives the orchestrator that spawned it."""

from __future__ import annotations

import ctypes
import os
import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Ask the kernel to SIGKILL us when the parent dies; fall back to polling in still_orphaned()."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except OSError:
            pass
    # The parent may already have died between fork and prctl.
    if parent_pid and os.getppid() != parent_pid:
        os._exit(3)


def orphaned(parent_pid: int) -> bool:
    return bool(parent_pid) and os.getppid() != parent_pid
