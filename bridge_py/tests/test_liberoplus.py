"""The LIBERO-Plus instance catalogue, asset check and seeded sensor noise, on the installed package."""

import os
import re
import tempfile

import numpy as np
import pytest

os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="liberoplus-config-"))

from fomo_bridge import liberoplus_tasks as lp  # noqa: E402
from fomo_bridge import sensor_noise  # noqa: E402
from fomo_bridge.init_states import load_init_states  # noqa: E402

COUNTS = {"libero_spatial": 2402, "libero_object": 2518, "libero_goal": 2591, "libero_10": 2519}
SUFFIX_WORDS = re.compile(r"\b(view|initstate|noise|light|table|tb|add|level\d+|sample\d+|language)\b \d")


@pytest.fixture(scope="module")
def catalogue():
    return {s: lp.suite_instances(s) for s in lp.SUITES}


def test_instance_counts(catalogue):
    assert {s: len(v) for s, v in catalogue.items()} == COUNTS


def test_clean_prompts_never_carry_the_file_name_suffix(catalogue):
    leaks = 0
    for items in catalogue.values():
        for i in items:
            assert not SUFFIX_WORDS.search(i.language), (i.name, i.language)
            if "_language_" not in i.name and i.name != i.base_name:
                # upstream's prompt is the whole file name: the leak this catalogue fixes
                assert i.upstream_language != i.language
                leaks += 1
    assert leaks > 8000


def test_language_instances_use_their_rewritten_instruction(catalogue):
    i = next(x for x in catalogue["libero_spatial"] if "_language_" in x.name)
    base = lp.language_from_task_name(i.base_name)
    assert i.language == i.upstream_language == lp.bddl_language(i.scene_bddl_file)
    assert i.language != base


def test_every_instance_resolves_to_existing_files(catalogue):
    for items in catalogue.values():
        for i in items:
            assert os.path.exists(i.scene_bddl_file), i.name
            assert os.path.exists(i.init_states_file), i.name


def test_layout_init_state_is_one_row():
    i = next(x for x in lp.suite_instances("libero_object") if "_level" in x.name)
    states = load_init_states(i.init_states_file, single=True)
    assert states.shape[0] == 1


def test_asset_check_finds_a_missing_light_scene_and_passes_a_present_camera_one():
    items = lp.suite_instances("libero_goal")
    light = next(x for x in items if re.search(r"_light_\d+$", x.name))
    camera = next(x for x in items if "_view_" in x.name and "_view_0_0_100_0_0_" not in x.name)
    assert lp.missing_assets(light.scene_bddl_file), light.name
    assert any("light" in m for m in lp.missing_assets(light.scene_bddl_file))
    assert lp.missing_assets(camera.scene_bddl_file) == []


def test_sensor_noise_is_seeded_and_changes_pixels():
    img = (np.random.default_rng(0).random((256, 256, 3)) * 255).astype(np.uint8)
    for noise in (5, 15, 25, 35):  # motion, gaussian, zoom blur, fog (glass blur is slow)
        a = sensor_noise.apply(noise, img, seed=7, init_state_index=0, frame=1)
        b = sensor_noise.apply(noise, img, seed=7, init_state_index=0, frame=1)
        assert a.shape == img.shape and a.dtype == np.uint8
        assert np.array_equal(a, b), noise
        assert not np.array_equal(a, img), noise
    # the random parts (motion angle, fog fractal) follow the seed
    assert not np.array_equal(sensor_noise.apply(35, img, 7, 0, 1), sensor_noise.apply(35, img, 7, 0, 2))
    state = np.random.get_state()[1].copy()
    sensor_noise.apply(35, img, 7, 0, 3)
    assert np.array_equal(state, np.random.get_state()[1]), "the global RNG is restored"


def test_robot_instance_starts_at_its_variants_joints_not_the_base_init_state():
    os.environ.setdefault("MUJOCO_GL", "egl")
    from fomo_bridge.libero_env import LiberoTask

    items = lp.suite_instances("libero_spatial")
    index = next(i.index for i in items if i.robot_variant != 0 and i.noise == 0 and "_view_0_0_100_0_0_" in i.name)
    task = LiberoTask("libero_spatial", index, [], 32, 32, horizon=20, benchmark="liberoplus")
    try:
        task.reset(0, seed=7)
        robot = task.env.env.robots[0]
        joints = np.array(task.env.sim.data.qpos[robot._ref_joint_pos_indexes])
        np.testing.assert_allclose(joints, robot.init_qpos, atol=1e-9)
        base = task.init_states[0][1:][robot._ref_joint_pos_indexes]  # state = [time, qpos, qvel]
        assert np.abs(joints - base).max() > 0.01, "the variant's offset survives the base init state"
        objects = task.env.sim.data.qpos[len(robot.init_qpos) + 2 :]
        np.testing.assert_allclose(objects, task.init_states[0][1 + len(robot.init_qpos) + 2 : 1 + len(task.env.sim.data.qpos)])
    finally:
        task.close()
