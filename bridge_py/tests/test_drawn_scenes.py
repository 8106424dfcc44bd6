"""`demos --scenes drawn`: a drawn scene is the reference loop's own placement draw (LIBERO's
`env.reset()` from the BDDL's regions, the env seeded once) with no init state set over it, byte
for byte, and no official init state holds it.

The reference is written as the field's loops make their env calls (np.random.seed(seed), one
OffScreenRenderEnv, env.seed(seed), reset() per trial), stopping before set_init_state."""

from __future__ import annotations

import os
import tempfile

import numpy as np

os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="libero-config-"))

from fomo_bridge.libero_env import LiberoTask  # noqa: E402

SEED = 1000
CAMERAS = ["agentview", "robot0_eye_in_hand"]
SIZE = 32


def reference_draws(env_class, bddl_file: str, trials: int) -> list[np.ndarray]:
    np.random.seed(SEED)
    env = env_class(bddl_file_name=bddl_file, camera_heights=SIZE, camera_widths=SIZE)
    try:
        env.seed(SEED)
        out = []
        for _ in range(trials):
            env.reset()
            out.append(np.asarray(env.get_sim_state(), dtype=np.float64).copy())
        return out
    finally:
        env.close()


def test_drawn_scenes_are_the_resets_own_draws_and_no_official_state() -> None:
    # libero_object task 1: ten objects placed in their BDDL regions by every reset.
    task = LiberoTask("libero_object", 1, CAMERAS, SIZE, SIZE, horizon=40)
    try:
        got, reports = {}, {}
        # Out of order on one worker (trial 1, then 0: a rebuild and a replay of resets).
        for k in (1, 0):
            task.reset(0, SEED, trial=k, drawn=True)
            got[k], reports[k] = task.sim_state().copy(), task.drawn_scene
        env_class, bddl, official = task._env_class(), task.info.bddl_file, np.asarray(task.init_states)
        # A drawn reset takes neither a fixed init state nor a perturbation.
        for bad in ({"init_state": official[0]}, {"perturbation": {"family": "camera"}}):
            try:
                task.reset(0, SEED, trial=0, drawn=True, **bad)
            except ValueError as e:
                assert "drawn scene" in str(e)
            else:
                raise AssertionError(f"a drawn reset accepted {list(bad)}")
    finally:
        task.close()
    want = reference_draws(env_class, bddl, 2)
    for k in (0, 1):
        assert got[k].tobytes() == want[k].tobytes(), f"trial {k}: the drawn scene is not the reference reset's"
        gaps = np.abs(official[:, 1:] - got[k][None, 1:]).max(axis=1)
        assert reports[k]["nearest_index"] == int(np.argmin(gaps))
        assert reports[k]["nearest_official"] == float(gaps.min()) > 1e-3, reports[k]
    assert got[0].tobytes() != got[1].tobytes(), "each trial draws its own scene"
