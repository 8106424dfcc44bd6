"""The BDDL goal as the expert plans it: which predicates, in which order, and how to test them."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from ..simtypes import SimEnv

PICK_PLACE = ("on", "in")
ARTICULATED = ("open", "close", "turnon", "turnoff")
# How each articulated predicate is tested on one joint position, by the object's own method
# (the same functions LIBERO's predicates call).
_JOINT_TEST = {"open": "is_open", "close": "is_close", "turnon": "turn_on", "turnoff": "turn_off"}


class ExpertUnsupported(Exception):
    """A goal predicate the expert has no skill for."""


@dataclass(frozen=True)
class Goal:
    predicate: str
    args: tuple[str, ...]
    # A step the expert adds itself (opening a closed drawer before filling it): tried once and
    # never the reason to give up, since the BDDL goal does not ask for it.
    optional: bool = False

    def __str__(self) -> str:
        return f"({self.predicate} {' '.join(self.args)})"

    def holds(self, env: SimEnv) -> bool:
        return bool(env._eval_predicate([self.predicate, *self.args]))


def parse(goal_state: list[list[str]]) -> list[Goal]:
    goals = []
    for state in goal_state:
        pred = str(state[0]).lower()
        if pred not in PICK_PLACE + ARTICULATED:
            raise ExpertUnsupported(f"goal predicate {pred!r} in {state} has no expert skill")
        goals.append(Goal(pred, tuple(str(a) for a in state[1:])))
    return goals


@dataclass
class Articulation:
    """One joint of an articulated object and the joint position that makes a predicate true."""

    joint: int
    qpos_addr: int
    target_q: float
    owner: str  # the object whose test decides (a drawer region's cabinet, the microwave)

    def q(self, data: mujoco.MjData) -> float:
        return float(data.qpos[self.qpos_addr])


def articulation(env: SimEnv, goal: Goal) -> Articulation:
    """The joint the predicate is about, and the end of its range where the predicate holds."""
    name = goal.args[0]
    model = env.sim.model._model
    if name in env.object_sites_dict:
        site = env.object_sites_dict[name]
        joints, owner = list(site.joints or []), env.object_states_dict[name].parent_name
    else:
        joints, owner = list(env.get_object(name).joints), name
    if not joints:
        raise ExpertUnsupported(f"{goal}: {name} has no joint to move")
    test = getattr(env.get_object(owner), _JOINT_TEST[goal.predicate])
    jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joints[0])
    if jid < 0:
        raise ExpertUnsupported(f"{goal}: joint {joints[0]!r} not in the model")
    lo, hi = (float(v) for v in model.jnt_range[jid])
    # Search the range from the far end inward for where the object's own test passes.
    for frac in np.linspace(0.0, 1.0, 41):
        for end, other in ((hi, lo), (lo, hi)):
            q = end + (other - end) * frac * 0.5
            if test(q):
                return Articulation(int(jid), int(model.jnt_qposadr[jid]), q, owner)
    raise ExpertUnsupported(f"{goal}: no position of joint {joints[0]!r} in [{lo}, {hi}] satisfies it")


def container_of(env: SimEnv, region: str) -> str | None:
    """The articulated object a region lies in (a drawer, the microwave), if any."""
    if region not in env.object_sites_dict:
        return None
    site = env.object_sites_dict[region]
    if site.joints:
        return region
    parent = env.object_states_dict[region].parent_name
    obj = env.get_object(parent)
    if parent in env.fixtures_dict and hasattr(obj, "is_open") and list(getattr(obj, "joints", []) or []):
        return parent
    return None


def order(env: SimEnv, goals: list[Goal]) -> list[Goal]:
    """Opens first (adding the implicit "open the drawer" of "put the bowl in the drawer"), then
    pick-and-place, then closes, then knobs: closing a drawer before filling it would undo the task."""
    opens = [g for g in goals if g.predicate == "open"]
    for g in goals:
        if g.predicate == "in":
            container = container_of(env, g.args[1])
            if container and not any(o.args[0] == container for o in opens) and not env._eval_predicate(["open", container]):
                opens.append(Goal("open", (container,), optional=True))
    places = [g for g in goals if g.predicate in PICK_PLACE]
    closes = [g for g in goals if g.predicate == "close"]
    knobs = [g for g in goals if g.predicate in ("turnon", "turnoff")]
    return opens + places + closes + knobs
