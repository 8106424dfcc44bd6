"""The native perturbation engine's simulator-side families on a real LIBERO scene: each changes what
it should, nothing else, and is bit-identical for the same parameters."""

import os
import tempfile

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="libero-config-"))

from fomo_bridge.libero_env import LiberoTask  # noqa: E402
from fomo_bridge.perturb import _movable_objects  # noqa: E402

CAMERAS = ["agentview", "robot0_eye_in_hand"]
SPECS = {
    "camera": {"camera": {"name": "agentview", "azimuth_deg": 12.0, "elevation_deg": 4.0, "distance_scale": 1.1, "fovy_delta_deg": 3.0}},
    "light": {"light": {"diffuse_scale": 0.4, "color": [1.0, 0.95, 0.9], "direction_deg": 20.0, "ambient_delta": -0.05, "shadows": True}},
    "background": {
        "background": {
            "floor_rgba": [0.6, 0.3, 0.3, 1],
            "wall_rgba": [0.3, 0.5, 0.7, 1],
            "table_rgba": [0.8, 0.8, 0.5, 1],
            "texture": "checker",
            "texture_mix": 0.45,
            "texture_seed": 3,
        }
    },
    "robot": {"robot": {"joint_offset": [0.05, -0.05, 0.05, 0.06, -0.05, 0.05, 0.08]}},
    "layout": {"layout": {"displacement_m": 0.04, "direction_deg": 30.0, "fallback_index": 0}},
    "distractors": {
        "layout": {
            "displacement_m": 0.03,
            "direction_deg": 100.0,
            "fallback_index": 0,
            "distractors": 2,
            # cookies are already in this scene: skipped, so the instruction stays unambiguous
            "distractor_categories": ["cookies", "ketchup", "milk"],
            "distractor_points": [[0.1, 0.1], [0.9, 0.9], [0.5, 0.1], [0.1, 0.9], [0.9, 0.1], [0.5, 0.5]],
        }
    },
}


def scene(spec):
    task = LiberoTask("libero_spatial", 0, CAMERAS, 64, 64, horizon=20)
    try:
        applied = task.reset(0, seed=7, perturbation=spec)
        images = {c: task.render(c) for c in CAMERAS}
        env = task.env
        objects = {n: np.array(env.sim.data.qpos[a : a + 3]) for n, a in _movable_objects(env).items()}
        joints = np.array(env.sim.data.qpos[env.env.robots[0]._ref_joint_pos_indexes])
        return {"applied": applied, "images": images, "state": task.sim_state(), "objects": objects, "joints": joints}
    finally:
        task.close()


_SCENES: dict = {}


def perturbed(family):
    """One build per family for the whole module (a LIBERO env takes seconds to build)."""
    if family not in _SCENES:
        _SCENES[family] = scene(SPECS.get(family))
    return _SCENES[family]


@pytest.fixture(scope="module")
def base():
    return perturbed("none")


def diff(a, b):
    return float(np.abs(a.astype(np.float64) - b.astype(np.float64)).mean())


@pytest.mark.parametrize("family", sorted(SPECS))
def test_family_is_bit_identical_for_the_same_parameters(family):
    a, b = perturbed(family), scene(SPECS[family])
    assert a["applied"] == b["applied"]
    for c in CAMERAS:
        assert np.array_equal(a["images"][c], b["images"][c]), c
    assert np.array_equal(a["state"], b["state"])


def test_camera_moves_the_agentview_image_only(base):
    p = perturbed("camera")
    assert diff(p["images"]["agentview"], base["images"]["agentview"]) > 10
    assert np.array_equal(p["images"]["robot0_eye_in_hand"], base["images"]["robot0_eye_in_hand"])
    assert np.array_equal(p["state"], base["state"]), "a camera change is not a state change"


def test_light_changes_brightness_not_state(base):
    p = perturbed("light")
    assert p["images"]["agentview"].mean() < base["images"]["agentview"].mean() - 10, "diffuse x0.4 darkens"
    assert np.array_equal(p["state"], base["state"])


def test_background_changes_surfaces_not_state(base):
    p = perturbed("background")
    assert diff(p["images"]["agentview"], base["images"]["agentview"]) > 5
    assert set(p["applied"]["background"]["changed"]) >= {"floorplane", "walls_mat", "table_mat", "tex-table"}
    assert np.array_equal(p["state"], base["state"])


def test_robot_offsets_the_initial_joints_only(base):
    p = perturbed("robot")
    np.testing.assert_allclose(p["joints"] - base["joints"], SPECS["robot"]["robot"]["joint_offset"], atol=1e-9)
    for name, pos in base["objects"].items():
        np.testing.assert_array_equal(p["objects"][name], pos, err_msg=name)


def test_layout_moves_the_target_and_nothing_else(base):
    p = perturbed("layout")
    moved = p["applied"]["layout"]["moved"]
    assert moved == ["akita_black_bowl_1"], "the goal's manipulated object"
    offset = np.array(p["applied"]["layout"]["offset_m"])
    assert abs(np.linalg.norm(offset) - 0.04) < 1e-3
    for name, pos in base["objects"].items():
        if name in moved:
            np.testing.assert_allclose(p["objects"][name][:2] - pos[:2], offset, atol=1e-9)
        else:
            np.testing.assert_array_equal(p["objects"][name], pos, err_msg=name)
    np.testing.assert_array_equal(p["joints"], base["joints"])


def test_an_impossible_layout_is_refused_not_run():
    from fomo_bridge.perturb import PerturbationInfeasible

    with pytest.raises(PerturbationInfeasible, match="no displacement"):
        scene({"layout": {"displacement_m": 2.0, "direction_deg": 0.0, "fallback_index": 0}})


def test_distractors_come_from_libero_and_leave_the_scene_as_it_was(base):
    p = perturbed("distractors")
    placed = p["applied"]["layout"]["distractors"]
    assert [d["category"] for d in placed] == ["ketchup", "milk"]
    assert set(p["objects"]) == set(base["objects"]) | {"fomo_distractor_1", "fomo_distractor_2"}
    moved = p["applied"]["layout"]["moved"]
    for name, pos in base["objects"].items():
        if name not in moved:
            np.testing.assert_array_equal(p["objects"][name], pos, err_msg=name)
    np.testing.assert_array_equal(p["joints"], base["joints"])
    for d in placed:
        xy = np.array(d["xy"])
        assert np.linalg.norm(xy - p["objects"]["plate_1"][:2]) >= 0.08, "never on or next to the goal"


def test_a_family_the_worker_does_not_know_is_refused_by_name():
    from fomo_bridge import perturb

    spec = {"source": "fomo-plus", "family": "warp", "severity": 2, "warp": {"strength": 1}}
    with pytest.raises(ValueError, match="unknown perturbation family warp"):
        perturb.apply(None, spec)
