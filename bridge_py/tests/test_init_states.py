"""LIBERO's init-state files are read without torch, and nothing but numpy arrays is unpickled."""

import os
import pickle
import zipfile

import numpy as np
import pytest

from fomo_bridge.init_states import load_init_states
from fomo_bridge.libero_tasks import SUITES, suite_tasks


def _archive(path, payload: bytes):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("archive/data.pkl", payload)
        z.writestr("archive/version", "3\n")


def test_reads_a_numpy_payload(tmp_path):
    states = np.random.default_rng(0).normal(size=(3, 9))
    _archive(tmp_path / "s.init", pickle.dumps(states, protocol=2))
    np.testing.assert_array_equal(load_init_states(str(tmp_path / "s.init")), states)


def test_refuses_anything_else(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("true",))

    _archive(tmp_path / "e.init", pickle.dumps(Evil()))
    with pytest.raises(pickle.UnpicklingError, match="only numpy arrays"):
        load_init_states(str(tmp_path / "e.init"))


def test_every_official_suite_has_fifty_states_per_task():
    counts = {s: len(suite_tasks(s)) for s in SUITES}
    assert counts == {"libero_spatial": 10, "libero_object": 10, "libero_goal": 10, "libero_10": 10, "libero_90": 90}
    for suite in ("libero_spatial", "libero_10"):
        for task in suite_tasks(suite):
            states = load_init_states(task.init_states_file)
            assert states.shape[0] == 50 and states.shape[1] > 40, (task.name, states.shape)


def test_instructions_follow_libero_naming():
    goal = suite_tasks("libero_goal")
    assert goal[8].language == "put the bowl on the plate"
    long = suite_tasks("libero_10")
    assert all(not t.language[0].isupper() and "SCENE" not in t.language for t in long), [t.language for t in long]
