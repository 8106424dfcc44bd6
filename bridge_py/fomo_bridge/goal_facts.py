"""What an episode did towards its BDDL goal, read from the simulator's privileged state after every
env step and never shown to the policy: which goal predicates held (at the end, at any time), what the
gripper touched, grasped and lifted, and how close the moved object came to its target. The
orchestrator turns these facts into one failure class (`fomo_core::failure`, docs/reports.md); this
module only observes."""

from __future__ import annotations

from typing import Any

import numpy as np

from .simtypes import SimEnv

PICK_PLACE = ("on", "in")
# Above its height at the reset, while grasped, by this much (m): lifted.
LIFT_M = 0.03
# A best distance that improves by less than this (m) is no progress.
PROGRESS_M = 0.01


class GoalWatch:
    """Facts of one episode, from its reset on. `env` is the LIBERO problem env
    (`OffScreenRenderEnv.env`)."""

    def __init__(self, env: SimEnv) -> None:
        self.env = env
        self.goals: list[list[str]] = [[str(g[0]).lower(), *(str(a) for a in g[1:])] for g in env.parsed_problem["goal_state"]]
        # What each predicate moves (on / in) or operates (open, close, turnon, turnoff: the fixture).
        self.subjects = list(dict.fromkeys(self._owner(g[1]) if g[0] not in PICK_PLACE else g[1] for g in self.goals))
        self.movers = [g[1] for g in self.goals if g[0] in PICK_PLACE and g[1] in env.obj_body_id]
        # Where the moved objects go (the basket a region lies in): touching them is not touching a wrong object.
        self.targets = {self._owner(g[2]) for g in self.goals if g[0] in PICK_PLACE and len(g) > 2}
        model = env.sim.model
        self.gripper_geoms = {model.geom_name2id(n) for n in _names(env.robots[0].gripper.contact_geoms)}
        # Every movable object, and the fixtures the goal names (a cabinet to open, the basket a
        # region lies in): the table under everything is no object the policy could mistake.
        self.owner: dict[int, str] = {}
        named = set(self.subjects) | self.targets
        for name in list(env.objects_dict) + [f for f in env.fixtures_dict if f in named]:
            for geom in _names(env.get_object(name).contact_geoms):
                try:
                    self.owner[model.geom_name2id(geom)] = name
                except ValueError:
                    continue
        self.start_z = {m: float(self._pos(m)[2]) for m in self.movers}
        self.held_at_start = self._held()
        self.held_ever = [False] * len(self.goals)
        self.held_now = list(self.held_at_start)
        self.touched: set[str] = set()
        self.grasped = self.lifted = self.lost_after_lift = False
        self.carrying = False
        self.steps = 0
        self.best: float | None = self._distance()
        self.last_progress = 0

    def _owner(self, region: str) -> str:
        """The object or fixture a region belongs to (itself when it is one)."""
        states = self.env.object_states_dict
        if region in self.env.object_sites_dict and region in states:
            return str(states[region].parent_name)
        return region

    def _pos(self, name: str) -> np.ndarray:
        if name in self.env.obj_body_id:
            return np.asarray(self.env.sim.data.body_xpos[self.env.obj_body_id[name]])
        return np.asarray(self.env.sim.data.get_site_xpos(name))

    def _held(self) -> list[bool]:
        return [bool(self.env._eval_predicate(g)) for g in self.goals]

    def _distance(self) -> float | None:
        """The largest distance (m) of a moved object to its target over the pick-and-place
        predicates; None when the goal moves nothing."""
        d = [float(np.linalg.norm(self._pos(g[1]) - self._pos(g[2]))) for g in self.goals if g[0] in PICK_PLACE and g[1] in self.movers]
        return max(d) if d else None

    def update(self) -> None:
        """After one env step."""
        self.steps += 1
        self.held_now = self._held()
        self.held_ever = [a or b for a, b in zip(self.held_ever, self.held_now, strict=True)]
        data = self.env.sim.data
        reached = any(s in self.touched for s in self.subjects)
        for c in data.contact[: data.ncon]:
            for mine, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                if mine in self.gripper_geoms and other in self.owner:
                    self.touched.add(self.owner[other])
        holding = any(self.env._check_grasp(gripper=self.env.robots[0].gripper, object_geoms=self.env.get_object(m)) for m in self.movers)
        lifted_now = holding and any(self._pos(m)[2] - self.start_z[m] > LIFT_M for m in self.movers)
        # The first touch, grasp and lift of the goal object are progress, as is coming nearer.
        first_touch = not reached and any(s in self.touched for s in self.subjects)
        if first_touch or (holding and not self.grasped) or (lifted_now and not self.lifted):
            self.last_progress = self.steps
        self.grasped |= holding
        if lifted_now:
            self.lifted = self.carrying = True
        elif self.carrying and not holding:
            self.carrying, self.lost_after_lift = False, True
        d = self._distance()
        if d is not None and (self.best is None or d < self.best - PROGRESS_M):
            self.best, self.last_progress = d, self.steps
        if any(now and not was for now, was in zip(self.held_now, self.held_at_start, strict=True)):
            self.last_progress = self.steps

    def facts(self) -> dict[str, Any]:
        return {
            "predicates": [
                {"predicate": f"({' '.join(g)})", "held_at_start": s, "held_ever": e, "held_at_end": n}
                for g, s, e, n in zip(self.goals, self.held_at_start, self.held_ever, self.held_now, strict=True)
            ],
            "goal_objects": self.subjects,
            "touched_goal_object": any(s in self.touched for s in self.subjects),
            "touched_other_object": any(t not in self.subjects and t not in self.targets for t in self.touched),
            "grasped_goal_object": self.grasped,
            "lifted_goal_object": self.lifted,
            "dropped_after_lift": self.lost_after_lift,
            "closest_distance_m": self.best,
            "distance_at_end_m": self._distance(),
            "steps": self.steps,
            "last_progress_step": self.last_progress,
        }


def _names(geoms: Any) -> list[str]:
    return [geoms] if isinstance(geoms, str) else [str(g) for g in geoms]
