"""The goal facts (goal_facts.py) on episodes whose story is known, in the real simulator: the expert
with its grasp disabled grasps and lifts nothing (its open fingers, descending round the cream
cheese, brush only the tomato sauce beside it: the orchestrator's wrong_object); the full expert's
facts agree with LIBERO's own success check; and watching never changes the episode."""

from __future__ import annotations

import os
import tempfile

import numpy as np

os.environ.setdefault("LIBERO_CONFIG_PATH", tempfile.mkdtemp(prefix="libero-config-"))

from fomo_bridge.expert import Expert  # noqa: E402
from fomo_bridge.libero_env import LiberoTask  # noqa: E402

WARMUP = np.array([[0, 0, 0, 0, 0, 0, -1]] * 10, dtype=np.float64)


def run_expert(task: LiberoTask, steps: int, grasp: bool = True, watch: bool = True) -> bool:
    """The expert's actions after the warm-up, its gripper held open when `grasp` is False, the
    goal watched when `watch`. True on success."""
    task.reset(0, 7)
    if watch:
        task.watch_goal()
    else:
        task.watch = None
    task.step(WARMUP)
    assert task.env is not None
    expert = Expert(task.env.env)
    for _ in range(steps):
        action = expert.act()
        if not grasp:
            action = np.concatenate([action[:6], [-1.0]])
        if task.step(action[None, :]).done:
            return True
    return False


def test_the_expert_without_its_grasp_grasps_nothing() -> None:
    # libero_object task 1: put the cream cheese in the basket.
    task = LiberoTask("libero_object", 1, ["agentview"], 32, 32, horizon=400)
    try:
        assert not run_expert(task, 160, grasp=False)
        f = task.watch.facts()
        assert f["goal_objects"] == ["cream_cheese_1"]
        assert task.watch is not None and task.watch.touched == {"tomato_sauce_1"}, task.watch.touched
        assert not f["touched_goal_object"] and f["touched_other_object"], f
        assert not f["grasped_goal_object"] and not f["lifted_goal_object"], f
        assert [p["held_ever"] for p in f["predicates"]] == [False], f
        assert f["steps"] == 170

        # The full expert: the facts' predicate agrees with LIBERO's own success check.
        assert run_expert(task, 300)
        f = task.watch.facts()
        assert f["grasped_goal_object"] and f["lifted_goal_object"], f
        assert [p["held_at_end"] for p in f["predicates"]] == [task.success()] == [True]
        assert f["closest_distance_m"] < 0.1 and f["last_progress_step"] == f["steps"], f
    finally:
        task.close()


def test_watching_changes_nothing_in_the_episode() -> None:
    task = LiberoTask("libero_object", 1, ["agentview"], 32, 32, horizon=400)
    try:
        states = []
        for watch in (True, False):
            run_expert(task, 60, watch=watch)
            states.append(task.sim_state().copy())
        assert np.array_equal(states[0], states[1])
    finally:
        task.close()
