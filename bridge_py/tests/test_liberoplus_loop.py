"""LIBERO-Plus instances of every family that can be built here, against the published loop's calls.

LIBERO-Plus ships no evaluation loop: its README runs the stock LIBERO one with one trial per
instance (its table came from OpenVLA-OFT's run_libero_eval.py, seed 0, and openpi's
examples/libero/main.py, seed 7). The reference here makes that loop's env calls on the installed
package's own env class (`liberoplus.liberoplus.envs.OffScreenRenderEnv`, which parses the
instance's view / init-state / noise suffix itself): np.random.seed, the env, env.seed, reset(),
set_init_state(the instance's init state 0), 10 no-ops [0,0,0,0,0,0,-1], then steps. The worker
(LiberoTask) is driven as the orchestrator drives it. At every request the raw images, the proprio
and the sim state must be identical.

- Robot: three variants of different magnitudes (0.1, 0.3, 0.5 rad) in libero_spatial, and one in
  libero_goal (fixtures that every reset re-places) under OFT's seed 0. The variant's arm is built
  by the package; the loop's order keeps the controller's goals at the variant's pose
  (docs/liberoplus.md, "Robot instances").
- Language, Layout, Background: their own BDDL (Layout: its own single init state).
- Noise: up to the corruption's input. Upstream corrupts the agentview observation inside its
  wrapper's step(); a spy on the wrapper's corruption function records what it was given, which is
  what fomo-eval's worker must render (the orchestrator then corrupts it, sensor_noise.py).
- Camera runs in test_reference_loop.py; Light needs assets no registry has (as do all Background
  instances but 62 of libero_object's).

Images are 128x128 here (the loop order, not the resolution, is under test; 256 runs in
test_reference_loop.py), to keep the suite's time down.
"""

from __future__ import annotations

import importlib
import os
import re
import tempfile

import numpy as np
import pytest

os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="libero-config-"))
os.environ.setdefault("FOMO_LIBEROPLUS_CONFIG_PATH", tempfile.mkdtemp(prefix="liberoplus-config-"))

from fomo_bridge import liberoplus_tasks as lp  # noqa: E402
from test_reference_loop import CHUNK, actions, assert_same, load, reference_loop, worker_loop  # noqa: E402

SIZE = 128
REQUESTS = [0, CHUNK]
# The Panda arm LIBERO-Plus perturbs (`MountedPanda.init_qpos`, robots/new_init.py's starting point).
DEFAULT_ARM = np.array([0.0, -1.61037389e-01, 0.00, -2.44459747e00, 0.00, 2.22675220e00, np.pi / 4])


def find(suite: str, pattern: str) -> tuple[int, str]:
    """The first instance of `suite` (task order 0) whose name matches `pattern` at its end."""
    for i, name in enumerate(lp._names(suite)):
        if re.search(pattern + "$", name):
            return i, name
    raise LookupError(f"no {suite} instance ends with {pattern}")


def described(suite: str, pattern: str) -> tuple[int, dict]:
    """The instance as fomo-eval's `load_task` describes it (perturb/liberoplus.rs reads the names;
    tests/liberoplus.rs checks that side): scene file, base task, init-state file, robot variant."""
    index, name = find(suite, pattern)
    own = re.search(r"_level\d+_sample\d+$", name) is not None
    scene = name.split("_view_")[0]
    base = re.sub(r"_(language|light|table|tb|add)_\d+$", "", scene)
    suffix = re.search(r"_initstate_(\d+)", name)
    variant = int(suffix.group(1)) if suffix else 0
    group = name.split("_initstate_")[0] if "_initstate_" in name else ""
    spec = {"name": name, "scene": scene, "base": base, "own_init_state": own, "robot_variant": variant, "env_group": group}
    return index, spec


def run_both(suite: str, pattern: str, seed: int = 7, spy: list | None = None) -> tuple[list[dict], list[dict], object]:
    index, spec = described(suite, pattern)
    task = load("liberoplus", suite, index, spec, size=SIZE)
    plan = actions(CHUNK)
    try:
        got, _ = worker_loop(task, REQUESTS, plan, seed=seed)
        robot = task.env.env.robots[0]
        env_class, bddl, init_states = task._env_class(), task.info.bddl_file, task.init_states
    finally:
        task.close()
    (want,) = reference_loop(env_class, bddl, init_states, 1, REQUESTS, plan, seed=seed, size=SIZE)
    return got, want, robot


@pytest.mark.parametrize(
    "suite,variant,magnitude,seed",
    [
        ("libero_spatial", 13, 0.1, 7),
        ("libero_spatial", 250, 0.3, 7),
        ("libero_spatial", 450, 0.5, 7),
        ("libero_goal", 450, 0.5, 0),
    ],
)
def test_robot_instances_start_as_the_published_loop_starts_them(suite: str, variant: int, magnitude: float, seed: int) -> None:
    got, want, robot = run_both(suite, rf"_view_0_0_100_0_0_initstate_{variant}", seed=seed)
    # The package built the variant's arm: the default joints moved by the variant's magnitude
    # (robots/new_init.py: 0.1 rad for variants 1-100, ..., 0.5 for 401-500).
    assert abs(float(np.linalg.norm(np.asarray(robot.init_qpos) - DEFAULT_ARM)) - magnitude) < 1e-6
    for t, g, w in zip(REQUESTS, got, want, strict=True):
        assert_same(f"{suite} robot variant {variant} step {t}", g, w)


@pytest.mark.parametrize(
    "suite,pattern",
    [
        ("libero_spatial", r"_language_1_view_0_0_100_0_0_initstate_0"),
        ("libero_spatial", r"_level1_sample1"),
        ("libero_goal", r"_level2_sample1"),
        # One of the 62 Background instances registry assets can build (LIBERO's own textures).
        ("libero_object", r"alphabet_soup_and_place_it_in_the_basket_tb_18"),
    ],
)
def test_language_layout_and_background_instances_are_the_published_loops(suite: str, pattern: str) -> None:
    got, want, _ = run_both(suite, pattern)
    for t, g, w in zip(REQUESTS, got, want, strict=True):
        assert_same(f"{suite} {pattern} step {t}", g, w)


def spy_on_corruptions(monkeypatch: pytest.MonkeyPatch) -> list[np.ndarray]:
    """Records each image the LIBERO-Plus wrapper hands to its corruption functions (the module is
    imported by the worker's env class first, under its own config path)."""
    wrapper = importlib.import_module("liberoplus.liberoplus.envs.env_wrapper")
    seen: list[np.ndarray] = []
    for name in ("motion_blur", "gaussian_blur", "zoom_blur", "fog", "glass_blur"):
        original = getattr(wrapper, name)

        def spy(image, *args, _original=original, **kwargs):
            seen.append(np.array(image, dtype=np.uint8))
            return _original(image, *args, **kwargs)

        monkeypatch.setattr(wrapper, name, spy)
    return seen


# Upstream's fog (31-40) works on 256x256 images only; these are 128x128.
@pytest.mark.parametrize("suite,noise", [("libero_spatial", 15), ("libero_goal", 3)])
def test_noise_instances_render_what_upstream_corrupts(suite: str, noise: int, monkeypatch: pytest.MonkeyPatch) -> None:
    index, spec = described(suite, rf"_view_0_0_100_0_0_initstate_0_noise_{noise}")
    task = load("liberoplus", suite, index, spec, size=SIZE)
    plan = actions(CHUNK)
    try:
        env_class = task._env_class()
        seen = spy_on_corruptions(monkeypatch)
        got, _ = worker_loop(task, REQUESTS, plan)
        bddl, init_states = task.info.bddl_file, task.init_states
    finally:
        task.close()
    assert not seen, "the worker never lets the wrapper corrupt its renders"
    (want,) = reference_loop(env_class, bddl, init_states, 1, REQUESTS, plan, size=SIZE)
    # reset() corrupts once, every step once: warm-up 10, then CHUNK steps.
    assert len(seen) == 1 + 10 + CHUNK
    for t, g, w in zip(REQUESTS, got, want, strict=True):
        corrupted = w["agentview_image"]
        w = w | {"agentview_image": seen[10 + t]}
        assert_same(f"{suite} noise {noise} step {t}", g, w)
        assert not np.array_equal(corrupted, w["agentview_image"]), "upstream did corrupt its observation"


def test_one_env_serves_its_env_group_as_fresh_builds_would():
    """Three instances of one env group (libero_goal's wine rack, whose fixtures every reset
    re-places) on one worker, as the dispatcher hands them out: a Robot instance builds the env,
    then a Noise instance and another Robot instance (another magnitude) take it over. Each one's
    observations must be a fresh build's of that instance, byte for byte."""
    group = r"put_the_wine_bottle_on_the_rack_view_0_0_100_0_0_initstate_"
    order = [group + "10", group + "0_noise_2", group + "450"]
    plan = actions(CHUNK)
    shared, previous = {}, None
    try:
        for pattern in order:
            index, spec = described("libero_goal", pattern)
            task = load("liberoplus", "libero_goal", index, spec, size=SIZE)
            adopted = previous is not None and task.adopt(previous)
            if previous is not None:
                previous.close()
            assert adopted == (previous is not None), pattern
            shared[pattern] = worker_loop(task, REQUESTS, plan)[0]
            assert task.rebuilt == (previous is None), f"{pattern}: the env was {'' if task.rebuilt else 'not '}built"
            previous = task
    finally:
        if previous is not None:
            previous.close()
    for pattern in order:
        index, spec = described("libero_goal", pattern)
        fresh = load("liberoplus", "libero_goal", index, spec, size=SIZE)
        try:
            want = worker_loop(fresh, REQUESTS, plan)[0]
        finally:
            fresh.close()
        for t, g, w in zip(REQUESTS, shared[pattern], want, strict=True):
            for key in set(g) | set(w):
                assert np.array_equal(g[key], w[key]), f"{pattern} step {t}: {key} differs from a fresh build's"
