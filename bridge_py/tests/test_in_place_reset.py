"""The in-place reset (fomo_bridge/in_place_reset.py) against robosuite's hard reset, side by side.

Two envs of one task, built and seeded alike: one reset the way the reference loop resets (robosuite's
hard reset, every time, the first right after the build), one with InPlaceReset. Trial after trial, the model's fixture placement, the
state after set_init_state, both cameras' raw renders and the state after a few steps must be the
same bytes. The cases: fixtures re-placed on every reset (libero_goal 1), a scene whose placement
samplers keep state from their last draw (libero_spatial 4: what the scene's Python objects are
made anew for), a floor scene of free objects whose states drift in the last bits when the solver's
warm start differs (libero_object 3: what the two forwards of a new sim are replayed for), and a
LIBERO-Plus Robot instance (its own env class).
"""

from __future__ import annotations

import hashlib
import os
import tempfile

import numpy as np
import pytest

os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="libero-config-"))
os.environ.setdefault("MUJOCO_GL", "egl")

from fomo_bridge.in_place_reset import InPlaceReset, record_compiles  # noqa: E402
from fomo_bridge.libero_env import LiberoTask  # noqa: E402
from test_liberoplus import ROBOT_1  # noqa: E402

SEED = 7
TRIALS = 3
CAMERAS = ["agentview", "robot0_eye_in_hand"]


def digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def trials(task: LiberoTask, in_place: bool) -> tuple[list[list[str]], list[bool]]:
    env_class = task._env_class()
    np.random.seed(SEED)
    record_compiles()
    env = env_class(bddl_file_name=task.info.bddl_file, camera_names=CAMERAS, camera_heights=64, camera_widths=64, use_camera_obs=False)
    if hasattr(env, "noise"):
        env.noise = 0
    env.seed(SEED)
    resetter = InPlaceReset(env)
    rows, how = [], []
    try:
        for k in range(TRIALS):
            if in_place:
                how.append(resetter.reset())
            else:
                env.reset()
            env.set_init_state(task.init_states[k % len(task.init_states)])
            sim = env.sim
            row = [digest(sim.model.body_pos), digest(sim.model.body_quat), digest(env.get_sim_state())]
            row += [digest(sim.render(camera_name=c, width=64, height=64)) for c in CAMERAS]
            for _ in range(3):
                env.step([0.1, 0.0, -0.1, 0.0, 0.0, 0.0, -1.0])
            row.append(digest(env.get_sim_state()))
            rows.append(row)
    finally:
        env.close()
    return rows, how


CASES = [
    ("libero", "libero_goal", 1, None),
    ("libero", "libero_spatial", 4, None),
    ("libero", "libero_object", 3, None),
    ("liberoplus", "libero_spatial", 258, ROBOT_1),
]


@pytest.mark.parametrize("benchmark,suite,index,liberoplus", CASES, ids=[f"{c[1]}-{c[2]}" for c in CASES])
def test_in_place_resets_are_robosuites_hard_resets(benchmark, suite, index, liberoplus):
    task = LiberoTask(suite, index, CAMERAS, 64, 64, horizon=40, benchmark=benchmark, liberoplus=liberoplus)
    hard, _ = trials(task, in_place=False)
    soft, how = trials(task, in_place=True)
    assert how == [True] * TRIALS, "every reset in place, the first after the build too"
    for k in range(TRIALS):
        assert soft[k] == hard[k], f"trial {k}: {[i for i, (a, b) in enumerate(zip(soft[k], hard[k], strict=True)) if a != b]} differ"
    if suite == "libero_goal":
        assert len({r[0] for r in hard}) == TRIALS, "its fixtures move on every reset: the case tests their restore"


def test_a_changed_model_gets_a_hard_reset_that_undoes_the_change():
    task = LiberoTask("libero_goal", 1, CAMERAS, 64, 64, horizon=40)
    np.random.seed(SEED)
    record_compiles()
    env_class = task._env_class()
    env = env_class(bddl_file_name=task.info.bddl_file, camera_names=CAMERAS, camera_heights=64, camera_widths=64, use_camera_obs=False)
    try:
        resetter = InPlaceReset(env)
        assert resetter.reset()
        compiled = env.sim.model.cam_pos.copy()
        env.sim.model.cam_pos[:] += 0.1  # what a native camera perturbation does
        resetter.model_changed = True
        assert not resetter.reset(), "a changed model is recompiled"
        assert np.array_equal(env.sim.model.cam_pos, compiled)
        assert resetter.reset(), "and the next reset is in place again"
    finally:
        env.close()
