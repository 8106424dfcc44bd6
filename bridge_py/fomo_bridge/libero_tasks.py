"""The LIBERO task catalogue, read the way LIBERO's own benchmark module builds it.

We load LIBERO's task map by file path instead of importing `libero.libero.benchmark`, because
that package imports torch at module level only to read init-state files (see init_states.py).
Task order 0 (the identity order) is the one every published LIBERO number uses.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")


@dataclass(frozen=True)
class TaskInfo:
    suite: str
    index: int
    name: str
    language: str
    bddl_file: str
    init_states_file: str


def libero_root() -> str:
    spec = importlib.util.find_spec("libero.libero")
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError("the `libero` package is not installed in this Python environment")
    return os.path.dirname(spec.origin)


def load_task_map(package_root: str) -> dict[str, list[str]]:
    """`benchmark/libero_suite_task_map.py` of a LIBERO-shaped package, read by file path (both
    LIBERO and LIBERO-Plus import torch in their `benchmark` package)."""
    path = os.path.join(package_root, "benchmark", "libero_suite_task_map.py")
    spec = importlib.util.spec_from_file_location(f"_fomo_task_map_{os.path.basename(package_root)}", path)
    if spec is None or spec.loader is None:
        raise FileNotFoundError(path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.libero_task_map


def _task_map() -> dict[str, list[str]]:
    return load_task_map(libero_root())


def language_from_task_name(name: str) -> str:
    """LIBERO's rule (benchmark.grab_language_from_filename): the instruction is the file name's words."""
    if name[0].isupper():  # LIBERO-90 / LIBERO-10 names start with the scene, e.g. KITCHEN_SCENE3_...
        offset = 8 if "SCENE10" in name else 7
        words = name[name.find("SCENE") + offset :]
    else:
        words = name
    return " ".join(words.split("_"))


def suite_tasks(suite: str) -> list[TaskInfo]:
    if suite not in SUITES:
        raise KeyError(f"unknown LIBERO suite {suite!r}; known: {', '.join(SUITES)}")
    root = libero_root()
    names = _task_map()[suite]
    return [
        TaskInfo(
            suite=suite,
            index=i,
            name=name,
            language=language_from_task_name(name),
            bddl_file=os.path.join(root, "bddl_files", suite, f"{name}.bddl"),
            init_states_file=os.path.join(root, "init_files", suite, f"{name}.pruned_init"),
        )
        for i, name in enumerate(names)
    ]
