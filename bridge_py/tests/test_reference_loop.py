"""The worker's observations against the reference LIBERO evaluation loop, side by side.

The reference is written here as the field's scripts make their env calls (openpi
examples/libero/main.py, openvla run_libero_eval.py): np.random.seed(seed) once, one
OffScreenRenderEnv with robosuite's camera observables on (use_camera_obs=True, the default),
env.seed(seed), reset(), set_init_state(init_states[k]), 10 warm-up steps, then the observation
dict of every env.step. The worker (LiberoTask) renders only when an observation is asked for,
after a chunk of steps. Both are driven with the same deterministic actions; at every request the
images (raw, before the orchestrator's flip and resize), the proprio and the sim state must be
identical.

The reference's trial k sits in the scene of the (k+1)-th reset of its env after env.seed: the
worker's `reference` reset schedule must reach that scene whatever it ran before (in order, or
jumping ahead and back on one worker).
"""

from __future__ import annotations

import hashlib
import os
import tempfile

import numpy as np
import pytest

os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="libero-config-"))

from fomo_bridge.libero_env import PROPRIO_KEYS, LiberoTask  # noqa: E402

SEED = 7
CAMERAS = ["agentview", "robot0_eye_in_hand"]
SIZE = 256
WARMUP = [0.0] * 6 + [-1.0]
CHUNK = 5
CHUNKS = 3


def actions(n: int) -> np.ndarray:
    """A fixed smooth action sequence that moves the arm (and so the wrist camera)."""
    t = np.arange(n)[:, None]
    a = np.concatenate([0.4 * np.sin(0.3 * t + np.arange(6)), np.where(t % 8 < 4, -1.0, 1.0)], axis=1)
    return a.astype(np.float64)


def reference_loop(
    env_class,
    bddl_file: str,
    init_states: np.ndarray,
    trials: int,
    requests: list[int],
    plan: np.ndarray,
    seed: int = SEED,
    size: int = SIZE,
) -> list[list[dict]]:
    """The reference's env calls for trials 0..trials-1 of one task; returns, per trial, the
    observation at each step index in `requests` (counted after warm-up, 0 = the first policy
    observation)."""
    np.random.seed(seed)
    env = env_class(bddl_file_name=bddl_file, camera_heights=size, camera_widths=size)
    try:
        env.seed(seed)
        per_trial = []
        for k in range(trials):
            env.reset()
            obs = env.set_init_state(init_states[k])
            for _ in range(10):
                obs, _, _, _ = env.step(WARMUP)
            out = []
            for t in range(max(requests) + 1):
                if t in requests:
                    out.append({key: np.array(v) for key, v in obs.items()} | {"sim_state": np.array(env.get_sim_state())})
                if t < len(plan) and t < max(requests):
                    obs, _, _, _ = env.step(plan[t].tolist())
            per_trial.append(out)
        return per_trial
    finally:
        env.close()


def worker_loop(
    task: LiberoTask, requests: list[int], plan: np.ndarray, trial: int = 0, schedule: str = "reference", seed: int = SEED
) -> tuple[list[dict], list[dict]]:
    """The worker as the orchestrator drives it: reset, one warm-up chunk, then chunks of CHUNK
    actions, rendering after each. Also returns the images a render after the step would give
    (the timing before this fix), to show the difference is real."""
    task.reset(trial, seed, trial=trial, schedule=schedule)
    task.step(np.array([WARMUP] * 10), capture=True)
    got, late = [], []
    t = 0
    while True:
        if t in requests:
            got.append({c: task.render(c) for c in CAMERAS} | {k: v for k, v in task.proprio().items()} | {"sim_state": task.sim_state()})
            late.append({c: task._render_raw(c) for c in CAMERAS})
        if t >= max(requests):
            return got, late
        task.step(plan[t : t + CHUNK], capture=True)
        t += CHUNK


_SPATIAL_0 = "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate"
CASES = [
    ("libero", "libero_spatial", 0, None),
    # A LIBERO-Plus Camera instance (its env moves the camera; upstream runs one trial per instance),
    # described as fomo-eval's `load_task` describes it.
    (
        "liberoplus",
        "libero_spatial",
        608,
        {
            "name": f"{_SPATIAL_0}_view_0_0_100_2_352_initstate_0",
            "scene": _SPATIAL_0,
            "base": _SPATIAL_0,
            "own_init_state": False,
            "robot_variant": 0,
            "instruction": _SPATIAL_0.replace("_", " "),
        },
    ),
    # LIBERO-PRO instances of each dimension that can be built (Environment has no files), as
    # `load_task` describes them: Object (other objects), Task (another goal), Semantic (only the
    # BDDL's language differs, but the folder has init files of its own); Position, the
    # placements, runs below over three trials. Their reference is LIBERO-PRO's evaluator: the
    # same calls with the liberopro env class and the perturbed folder's BDDL and init states.
    ("liberopro", "libero_object", 0, {"folder": "libero_object_object", "task": "pick_up_the_alphabet_soup_and_place_it_in_the_basket"}),
    ("liberopro", "libero_goal", 31, {"folder": "libero_goal_task", "task": "put_the_bowl_on_the_stove"}),
    ("liberopro", "libero_goal", 21, {"folder": "libero_goal_lan", "task": "put_the_bowl_on_the_stove"}),
]


def load(benchmark: str, suite: str, task_index: int, instance: dict | None, size: int = SIZE) -> LiberoTask:
    extra = {} if instance is None else {benchmark: {"instruction": "-"} | instance}
    return LiberoTask(suite, task_index, CAMERAS, size, size, horizon=600, benchmark=benchmark, **extra)


def assert_same(where: str, g: dict, w: dict) -> None:
    for cam in CAMERAS:
        ref = w[f"{cam}_image"]
        assert g[cam].shape == ref.shape and g[cam].dtype == ref.dtype
        diff = int(np.count_nonzero(g[cam] != ref))
        assert diff == 0, f"{where} {cam}: {diff} values differ from the reference's image"
    for k in PROPRIO_KEYS:
        if k in w:
            assert np.array_equal(g[k], w[k]), (where, k)
    assert hashlib.sha256(g["sim_state"].tobytes()).digest() == hashlib.sha256(w["sim_state"].tobytes()).digest(), where


@pytest.mark.parametrize("benchmark,suite,task_index,instance", CASES)
def test_observations_are_the_reference_loops(benchmark: str, suite: str, task_index: int, instance: dict | None) -> None:
    task = load(benchmark, suite, task_index, instance)
    if benchmark == "liberopro":
        assert task.info.bddl_file.endswith(f"/{instance['folder']}/{instance['task']}.bddl")
        assert task.info.init_states_file.endswith(f"/{instance['folder']}/{instance['task']}.pruned_init")
    requests = [CHUNK * i for i in range(CHUNKS + 1)]
    plan = actions(CHUNK * CHUNKS)
    try:
        got, late = worker_loop(task, requests, plan)
        env_class = task._env_class()
    finally:
        task.close()
    (want,) = reference_loop(env_class, task.info.bddl_file, task.init_states, 1, requests, plan)
    late_differs = 0
    for t, g, w, late_image in zip(requests, got, want, late, strict=True):
        assert_same(f"{suite} task {task_index} step {t}", g, w)
        late_differs += sum(int(not np.array_equal(late_image[cam], w[f"{cam}_image"])) for cam in CAMERAS)
    # Rendering after env.step returned (one physics substep later) does not give these images.
    assert late_differs > 0


@pytest.mark.parametrize(
    "benchmark,suite,task_index,instance,order",
    [
        ("libero", "libero_spatial", 0, None, (0, 1, 2)),
        ("libero", "libero_spatial", 1, None, (0, 1, 2)),
        ("libero", "libero_goal", 0, None, (0, 1, 2)),
        # LIBERO-PRO runs 50 trials per instance as LIBERO does: the same reset schedule, also out of
        # order (trial 2 first, then 0: rebuilds and replays; then 1: reuses the env).
        ("liberopro", "libero_goal", 18, {"folder": "libero_goal_swap", "task": "put_the_bowl_on_the_plate"}, (2, 0, 1)),
    ],
)
def test_trials_sit_in_the_reference_loops_scenes(
    benchmark: str, suite: str, task_index: int, instance: dict | None, order: tuple[int, ...]
) -> None:
    """Trials 0-2 of two tasks of each of two suites whose fixtures (cabinet, stove) every reset
    re-places, at the first policy observation of each trial (after warm-up): one worker, in the
    given order, reusing its env where it can. (libero_goal task 1 runs below, also out of order.)"""
    requests = [0]
    task = load(benchmark, suite, task_index, instance)
    try:
        got = {k: worker_loop(task, requests, actions(0), trial=k)[0] for k in order}
        env_class, bddl, init_states = task._env_class(), task.info.bddl_file, task.init_states
    finally:
        task.close()
    want = reference_loop(env_class, bddl, init_states, 3, requests, actions(0))
    for k in (0, 1, 2):
        assert_same(f"{suite} task {task_index} trial {k}", got[k][0], want[k][0])


def test_trials_sit_in_the_reference_loops_scenes_in_any_order() -> None:
    """libero_goal task 1 (stove and cabinet fixtures, which every reset re-places), trials 0-2:
    the reference runs them in order on one env; one worker runs them in order (reusing its env),
    another jumps to trial 2 first and then back to trial 0 (rebuilding and replaying resets)."""
    requests = [0, CHUNK]
    plan = actions(CHUNK)
    in_order = LiberoTask("libero_goal", 1, CAMERAS, SIZE, SIZE, horizon=600)
    jumping = LiberoTask("libero_goal", 1, CAMERAS, SIZE, SIZE, horizon=600)
    rebuilding = LiberoTask("libero_goal", 1, CAMERAS, SIZE, SIZE, horizon=600)
    try:
        # The `rebuild` schedule (runs made before the reference one): trial 1 in trial 0's scene.
        old, _ = worker_loop(rebuilding, [0], plan, trial=1, schedule="rebuild")
        got = {}
        for k in (0, 1, 2):
            got[k], _ = worker_loop(in_order, requests, plan, trial=k)
            assert in_order.rebuilt == (k == 0) and in_order.resets == k + 1, (k, in_order.rebuilt, in_order.resets)
        jumped = {}
        for k in (2, 0):
            jumped[k], _ = worker_loop(jumping, requests, plan, trial=k)
            assert jumping.rebuilt and jumping.resets == k + 1
        env_class, bddl, init_states = in_order._env_class(), in_order.info.bddl_file, in_order.init_states
    finally:
        in_order.close()
        jumping.close()
        rebuilding.close()
    want = reference_loop(env_class, bddl, init_states, 3, requests, plan)
    for k in (0, 1, 2):
        for t, g, w in zip(requests, got[k], want[k], strict=True):
            assert_same(f"in order: trial {k} step {t}", g, w)
    for k in (2, 0):
        for t, g, w in zip(requests, jumped[k], want[k], strict=True):
            assert_same(f"out of order: trial {k} step {t}", g, w)
    # The scenes really differ: trial 1 rebuilt into trial 0's placement is not the reference's trial 1.
    assert not np.array_equal(old[0]["agentview"], want[1][0]["agentview_image"])
