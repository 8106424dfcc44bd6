"""The scripted expert's pieces on real LIBERO scenes: goal parsing and ordering, the gripper
frame, grasp planning (centre vs rim, refused when blocked), and one articulated skill that has to
move a real joint until LIBERO's own predicate holds."""

import os
import tempfile

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="libero-config-"))

from fomo_bridge.expert import Expert, ExpertNoGrasp, ExpertUnsupported  # noqa: E402
from fomo_bridge.expert import control, goals, skills  # noqa: E402
from fomo_bridge.libero_env import LiberoTask  # noqa: E402

NOOP = np.array([[0, 0, 0, 0, 0, 0, -1.0]])


def settled(suite: str, task: int) -> LiberoTask:
    t = LiberoTask(suite, task, [], 32, 32, 400)
    t.reset(0, 0)
    t.step(np.repeat(NOOP, 10, axis=0))  # the official warm-up
    return t


def test_unknown_predicate_is_unsupported():
    with pytest.raises(ExpertUnsupported, match="stack"):
        goals.parse([["on", "a_1", "b_1"], ["stack", "a_1", "b_1"]])


def test_order_opens_a_closed_drawer_before_filling_it_and_closes_last():
    t = settled("libero_goal", 3)  # "open the top drawer and put the bowl inside": goal is only In
    env = t.env.env
    planned = goals.order(env, goals.parse(env.parsed_problem["goal_state"]))
    assert [g.predicate for g in planned] == ["open", "in"]
    assert planned[0].args == ("wooden_cabinet_1_top_region",)
    t.close()
    t = settled("libero_10", 3)  # "put the black bowl in the bottom drawer and close it"
    env = t.env.env
    planned = goals.order(env, goals.parse(env.parsed_problem["goal_state"]))
    assert [g.predicate for g in planned][-2:] == ["in", "close"]
    t.close()


def test_down_orientation_is_a_rotation_pointing_down_with_the_closing_axis_at_yaw():
    for yaw in (-2.0, 0.0, 0.7, 3.0):
        r = control.down_orientation(yaw)
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
        assert np.allclose(r[:, 2], [0, 0, -1])
        assert np.allclose(r[:2, 0], [np.cos(yaw), np.sin(yaw)])
        assert np.allclose(control.rotation_error(r, r), 0.0)
    small = control.down_orientation(0.3)
    assert np.allclose(control.rotation_error(small, control.down_orientation(0.0)), [0, 0, 0.3])


def test_grasps_centre_for_a_can_rim_for_a_bowl_and_refuses_a_blocked_object():
    t = settled("libero_object", 0)
    scene = skills.Scene(t.env.env)
    arm_pos = np.array(t.env.env.sim.data.site_xpos[t.env.env.robots[0].eef_site_id])
    can = skills.plan_grasp(scene, "alphabet_soup_1", arm_pos)
    assert can.kind == "centre"
    shape = scene.shape("alphabet_soup_1")
    assert shape.bottom < can.pos[2] < shape.top
    assert np.linalg.norm(can.pos[:2] - (shape.lo[:2] + shape.hi[:2]) / 2) < 0.01
    # Obstacle points packed around the can leave no room for the fingers.
    ring = [
        shape.rim_center() + 0.045 * np.array([np.cos(a), np.sin(a)]) * s
        for a in np.linspace(0, 2 * np.pi, 72, endpoint=False)
        for s in (0.8, 1.0, 1.2)
    ]
    blocked = np.array([[x, y, z] for x, y in ring for z in np.linspace(shape.bottom, shape.top + 0.05, 8)])
    scene.others = lambda *exclude: blocked  # type: ignore[method-assign]
    with pytest.raises(ExpertNoGrasp, match="alphabet_soup_1"):
        skills.plan_grasp(scene, "alphabet_soup_1", arm_pos)
    t.close()

    t = settled("libero_spatial", 0)
    scene = skills.Scene(t.env.env)
    bowl = skills.plan_grasp(scene, "akita_black_bowl_1", arm_pos)
    assert bowl.kind == "rim"
    centre = scene.shape("akita_black_bowl_1").rim_center()
    radial = (bowl.pos[:2] - centre) / np.linalg.norm(bowl.pos[:2] - centre)
    assert abs(abs(radial @ bowl.closing) - 1.0) < 1e-6, "the fingers close across the rim wall"
    t.close()


def test_the_knob_skill_turns_the_stove_on_by_libero_s_own_predicate():
    t = settled("libero_goal", 7)  # "turn on the stove"
    expert = Expert(t.env.env)
    assert not expert.goals[0].holds(t.env.env)
    done, steps = False, 0
    while not done and steps < 200:
        done = t.step(expert.act()[None, :]).done
        steps += 1
    assert done and t.success(), f"stove still off after {steps} steps, phase {expert.phase}"
    assert expert.phase.startswith("turnon:")
    t.close()


def test_a_grasp_its_own_steps_took_away_is_the_experts_failure_not_the_scenes():
    """libero_goal 3: the bowl is graspable as the scene is given, but the top drawer the expert
    opens first hangs over it. That is a failure of the expert (counted, with its phase), not
    `expert_no_grasp`, which says the scene as given leaves no grasp."""
    t = settled("libero_goal", 3)
    expert = Expert(t.env.env)  # the given scene has a grasp: no ExpertNoGrasp here
    steps = 0
    while expert.gave_up is None and steps < 250:
        t.step(expert.act()[None, :])
        steps += 1
    assert expert.done_goals == ["(open wooden_cabinet_1_top_region)"], expert.phase
    assert expert.phase.startswith("in:grasp: no collision-free grasp of akita_black_bowl_1 after the expert's earlier steps")
    assert (expert.act() == expert._idle()).all(), "having given up, it holds still"
    t.close()


def test_a_grasp_that_slipped_is_not_tried_again():
    """The expert is deterministic, so a retry of the grasp that slipped slips again from nearly the same
    state. libero_goal 5 ("push the plate to the front of the stove"), init state 5 as `validate`
    runs it (seed 7, its trial's reset): the plate's thin rim slips at the first rim point; the
    retry takes another and the task is solved (with one grasp for both, it failed `on:grasp`)."""
    t = LiberoTask("libero_goal", 5, [], 32, 32, 300)
    t.reset(5, 7, trial=5)
    t.step(np.repeat(NOOP, 10, axis=0))
    scene = skills.Scene(t.env.env)
    arm_pos = np.array(t.env.env.sim.data.site_xpos[t.env.env.robots[0].eef_site_id])
    first = skills.plan_grasp(scene, "plate_1", arm_pos)
    other = skills.plan_grasp(scene, "plate_1", arm_pos, avoid=[first])
    apart = np.linalg.norm(other.pos[:2] - first.pos[:2]) > skills.SAME_GRASP_DISTANCE
    assert apart or abs(other.closing @ first.closing) < np.cos(np.deg2rad(skills.SAME_GRASP_TURN))
    expert = Expert(t.env.env)
    done, steps, phases = False, 0, []
    while not done and steps < 290:
        done = t.step(expert.act()[None, :]).done
        steps += 1
        if not phases or phases[-1] != expert.phase:
            phases.append(expert.phase)
    assert done and t.success(), f"not solved in {steps} steps: {phases}"
    assert phases.count("on:lift") == 2, f"not one slip and one retry: {phases}"
    t.close()
