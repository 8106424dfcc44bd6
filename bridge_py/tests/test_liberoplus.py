"""The LIBERO-Plus file facts, asset check, instance loading and seeded sensor noise, on the installed package."""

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

# Instances these tests load, described as fomo-eval's Rust side describes them in `load_task`
# (perturb/liberoplus.rs reads the names; tests/liberoplus.rs checks that side).
ROBOT_1 = {
    "name": "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate_view_0_0_100_0_0_initstate_1",
    "scene": "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate",
    "base": "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate",
    "own_init_state": False,
    "robot_variant": 1,
    "instruction": "pick up the black bowl between the plate and the ramekin and place it on the plate",
}


@pytest.fixture(scope="module")
def goal():
    return lp.catalogue("libero_goal")


def test_the_catalogue_lists_the_task_map_and_every_bddl_and_init_file():
    for suite, n in COUNTS.items():
        names = lp._names(suite)
        assert len(names) == n
    c = lp.catalogue("libero_spatial")
    assert [t["index"] for t in c["tasks"]] == list(range(COUNTS["libero_spatial"]))
    stems = {os.path.splitext(f)[0] for f in os.listdir(c["bddl_dir"]) if f.endswith(".bddl")}
    assert set(c["bddl_files"]) == stems
    assert len(c["init_states"]) == 10 and set(c["init_states"].values()) == {50}
    # The words are LIBERO's rule on the whole name (what upstream sends), suffix included.
    robot = next(t for t in c["tasks"] if t["name"] == ROBOT_1["name"])
    assert robot["words"].endswith("on the plate view 0 0 100 0 0 initstate 1")


def test_bddl_files_carry_their_language_and_missing_assets(goal):
    language = [f for stem, f in goal["bddl_files"].items() if re.search(r"_language_\d+$", stem)]
    assert language and all(f["language"] for f in language)
    light = [f for stem, f in goal["bddl_files"].items() if re.search(r"_light_\d+$", stem)]
    assert light and all(any("light" in m for m in f["missing_assets"]) for f in light)
    camera = next(t["name"] for t in goal["tasks"] if "_view_" in t["name"] and "_view_0_0_100_0_0_" not in t["name"])
    base = goal["bddl_files"][camera.split("_view_")[0]]  # a Camera instance's scene is its base file
    assert base["missing_assets"] == [] and base["language"]


def test_an_instance_is_checked_against_the_task_map_and_resolves_to_existing_files():
    i = lp.instance("libero_spatial", 258, ROBOT_1)
    assert os.path.exists(i.scene_bddl_file) and os.path.exists(i.init_states_file)
    assert i.bddl_file.endswith("_initstate_1.bddl") and i.robot_variant == 1 and not i.single_init_state
    with pytest.raises(ValueError, match="another LIBERO-Plus install"):
        lp.instance("libero_spatial", 257, ROBOT_1)


def test_layout_init_state_is_one_row():
    index, name = next((i, n) for i, n in enumerate(lp._names("libero_object")) if "_level" in n)
    spec = {**ROBOT_1, "name": name, "scene": name, "base": "unused", "own_init_state": True, "robot_variant": 0}
    i = lp.instance("libero_object", index, spec)
    states = load_init_states(i.init_states_file, single=True)
    assert states.shape[0] == 1


def test_sensor_noise_is_seeded_and_changes_pixels():
    img = (np.random.default_rng(0).random((256, 256, 3)) * 255).astype(np.uint8)
    for noise in (5, 15, 25, 35):  # motion, gaussian, zoom blur, fog (glass blur is slow)
        a = sensor_noise.apply(noise, img, seed=7)
        b = sensor_noise.apply(noise, img, seed=7)
        assert a.shape == img.shape and a.dtype == np.uint8
        assert np.array_equal(a, b), noise
        assert not np.array_equal(a, img), noise
    # the random parts (motion angle, fog fractal) follow the seed, all 32 bits of it
    assert not np.array_equal(sensor_noise.apply(35, img, 7), sensor_noise.apply(35, img, 8))
    assert not np.array_equal(sensor_noise.apply(35, img, 7), sensor_noise.apply(35, img, 7 + 2**31))
    state = np.random.get_state()[1].copy()
    sensor_noise.apply(35, img, 3)
    assert np.array_equal(state, np.random.get_state()[1]), "the global RNG is restored"
    for bad in (img[..., 0], img.astype(np.float32)):
        with pytest.raises(ValueError, match="uint8"):
            sensor_noise.apply(15, bad, 1)
    with pytest.raises(ValueError, match="32 bits"):
        sensor_noise.apply(15, img, 2**32)
