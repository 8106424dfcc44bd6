"""A privileged scripted expert for LIBERO tasks (docs/expert.md).

It reads what no policy sees (object poses and collision geometry, the parsed BDDL goal) and emits
the same 7-D OSC_POSE delta actions any policy emits, one per env step. It is deterministic: the
same simulator state gives the same actions, so an episode is a pure function of (task, init
state, seed) as with every other policy.

Outcomes besides success/failure, raised before the first action:
- ExpertUnsupported: a goal predicate it has no skill for (episode `expert_unsupported`);
- ExpertNoGrasp: no collision-free grasp of a named object in the scene as given (episode
  `expert_no_grasp`), checked for the first object before any action. A grasp that the expert's
  own actions took away (a drawer it opened over the object) is its failure instead: it gives up
  with that phase, and the episode runs out its budget as a counted failure.
"""

from __future__ import annotations

from typing import Iterator

import mujoco
import numpy as np

from . import skills
from .control import OPEN, Arm
from .goals import ExpertUnsupported, Goal, articulation, order, parse
from .skills import ExpertGaveUp, ExpertNoGrasp
from ..simtypes import SimEnv

__all__ = ["Expert", "ExpertUnsupported", "ExpertNoGrasp"]

ATTEMPTS_PER_GOAL = 2


class Expert:
    def __init__(self, env: SimEnv) -> None:
        """`env`: the robosuite/LIBERO env after reset and init state."""
        self.env = env
        self.goals = order(env, parse(env.parsed_problem["goal_state"]))
        self.scene = skills.Scene(env)
        self.arm = Arm(env)
        self.current: Goal | None = None
        self.gave_up: str | None = None
        self.done_goals: list[str] = []
        self._attempts: dict[Goal, int] = {}
        self._plan = self._run()
        # Refuse an impossible first grasp before any action, as the bad-input rule asks.
        first = next((g for g in self.goals if g.predicate in ("on", "in")), None)
        if first is not None and not first.holds(env):
            skills.plan_grasp(self.scene, first.args[0], self.arm.pos)

    @property
    def phase(self) -> str:
        if self.gave_up:
            return self.gave_up
        if self.current is None:
            return "done" if self.done_goals else "start"
        return f"{self.current.predicate}:{self.arm.phase}"

    def act(self) -> np.ndarray:
        """The next action (one env step)."""
        try:
            return next(self._plan)
        except StopIteration:
            return self._idle()

    def _idle(self) -> np.ndarray:
        return np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, OPEN])

    def _run(self) -> Iterator[np.ndarray]:
        while True:
            pending = [g for g in self.goals if not g.holds(self.env) and not (g.optional and g in self._attempts)]
            if any(self._attempts.get(g, 0) >= ATTEMPTS_PER_GOAL for g in pending):
                # Out of attempts: stop, and keep the phase the last attempt ended in.
                self.gave_up = f"{self.phase} (goal {pending[0]} still false)"
                self.current = None
                return
            if not pending:
                self.current = None
                return
            goal = pending[0]
            self._attempts[goal] = self._attempts.get(goal, 0) + 1
            self.current = goal
            try:
                yield from self._skill(goal)
            except ExpertGaveUp as exc:
                self.gave_up = f"{goal.predicate}:{exc}"
                self.current = None
                return
            except ExpertNoGrasp as exc:
                if self.arm.steps == 0:
                    raise  # the scene as given leaves no grasp
                # The expert's own actions left none (an earlier attempt, a drawer it opened).
                self.gave_up = f"{goal.predicate}:grasp: {exc} after the expert's earlier steps"
                self.current = None
                return
            if goal.holds(self.env):
                self.done_goals.append(str(goal))

    def _skill(self, goal: Goal) -> Iterator[np.ndarray]:
        if goal.predicate in ("on", "in"):
            return skills.pick_and_place(self.arm, self.scene, goal)
        art = articulation(self.env, goal)
        if int(self.scene.model.jnt_type[art.joint]) == mujoco.mjtJoint.mjJNT_SLIDE:
            return skills.slide(self.arm, self.scene, goal, art)
        if skills.is_knob(self.scene, art):
            return skills.knob(self.arm, self.scene, goal, art)
        return skills.hinge(self.arm, self.scene, goal, art)
