"""The expert's skills, each a generator of actions through named phases.

pick_and_place: approach -> descend -> grasp -> lift -> move -> lower -> release -> retreat
slide (drawers): approach -> descend -> [grasp handle] -> push|pull -> release -> retreat
hinge (doors, knobs): approach -> descend -> push along the arc -> retreat
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import mujoco
import numpy as np

from . import geometry as geo
from .control import CLOSED, OPEN, Arm, Move, down_orientation, exp_rotation, facing, leaning, waypoints
from .goals import Articulation, Goal
from ..simtypes import SimEnv

FINGER_REACH = 0.045  # half the opening of the open gripper, pad to grip-site axis
MAX_GRASP_WIDTH = 0.065
CLEARANCE = 0.05


class ExpertNoGrasp(Exception):
    """No collision-free grasp of the named object."""


class ExpertGaveUp(Exception):
    """A skill could not finish (the grasp slipped twice); carries the phase."""


class Scene:
    """Bodies of the task's objects and fixtures, and their collision shapes, read on demand."""

    def __init__(self, env: SimEnv) -> None:
        self.env = env
        self.model, self.data = env.sim.model._model, env.sim.data._data
        self.bodies: dict[str, list[int]] = {}
        for name in list(env.objects_dict) + list(env.fixtures_dict):
            root = env.get_object(name).root_body
            self.bodies[name] = geo.subtree(self.model, geo.body_id(self.model, root))

    def shape(self, name: str) -> geo.Shape:
        return geo.shape_of(self.model, self.data, self.bodies[name])

    def others(self, *exclude: str) -> np.ndarray:
        skip = set(exclude)
        bodies = [b for n, bs in self.bodies.items() if n not in skip for b in bs]
        return geo.body_points(self.model, self.data, bodies)

    def body_pos(self, name: str) -> np.ndarray:
        return np.array(self.data.xpos[self.bodies[name][0]])



@dataclass
class Grasp:
    pos: np.ndarray
    closing: np.ndarray  # unit XY direction the fingers close along
    kind: str  # "centre" or "rim"


def _gripper_clear(obstacles: np.ndarray, pos: np.ndarray, closing: np.ndarray) -> bool:
    """A simple gripper model at a grasp pose: two finger boxes beside the grasp point, from just
    below it up to the hand, and the hand itself (a Panda hand is ~21 cm along the closing axis,
    starting ~6 cm above the fingertips). No obstacle point may lie inside any of them."""
    perp = np.array([-closing[1], closing[0]])
    axes = np.array([[closing[0], closing[1], 0.0], [perp[0], perp[1], 0.0], [0.0, 0.0, 1.0]])
    boxes = [(pos + np.array([*(side * FINGER_REACH * closing), 0.03]), np.array([0.012, 0.014, 0.04])) for side in (-1.0, 1.0)]
    boxes.append((pos + np.array([0.0, 0.0, 0.095]), np.array([0.105, 0.035, 0.03])))
    return all(geo.count_inside_box(obstacles, centre, axes, half) == 0 for centre, half in boxes)


def _rotated(v: np.ndarray, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([v[0] * np.cos(a) - v[1] * np.sin(a), v[0] * np.sin(a) + v[1] * np.cos(a)])


SAME_GRASP_DISTANCE = 0.02  # a grasp this near a slipped one, closing within SAME_GRASP_TURN of it,
SAME_GRASP_TURN = 30.0  # counts as the same grasp (the next rim grasp is 20 degrees round)


def _fresh_grasp(scene: Scene, name: str, arm_pos: np.ndarray, slipped: list[Grasp]) -> Grasp:
    """A grasp unlike every one in `slipped`, else (none left) the best one again."""
    if slipped:
        try:
            return plan_grasp(scene, name, arm_pos, avoid=slipped)
        except ExpertNoGrasp:
            pass
    return plan_grasp(scene, name, arm_pos)


def _unlike(pos: np.ndarray, closing: np.ndarray, avoid: list[Grasp]) -> bool:
    turn = np.cos(np.deg2rad(SAME_GRASP_TURN))
    return all(np.linalg.norm(pos[:2] - g.pos[:2]) > SAME_GRASP_DISTANCE or abs(float(closing @ g.closing)) < turn for g in avoid)


def plan_grasp(scene: Scene, name: str, arm_pos: np.ndarray, avoid: list[Grasp] | None = None) -> Grasp:
    """The first collision-free grasp of `name` in the order below, skipping any like one of
    `avoid` (grasps that slipped)."""
    avoid = avoid or []
    shape = scene.shape(name)
    obstacles = scene.others(name)
    # Centre grasps: across the narrowest axis of what lies between the finger pads at that height
    # (a moka pot is narrower at its top chamber than at its base), from high to low; turned a
    # little or slid along the object when the hand would hit a neighbour.
    heights = sorted({round(max(shape.bottom + 0.012, shape.top - dz), 4) for dz in (0.03, 0.045, 0.06)}, reverse=True)
    # Last, a pinch of the topmost part alone (a moka pot's lid knob on a body too wide to hold).
    bands = [(z, z - 0.015, z + 0.035) for z in heights] + [(shape.top - 0.008, shape.top - 0.015, shape.top + 0.001)]
    for i, (z, lo, hi) in enumerate(bands):
        band = shape.points[(shape.points[:, 2] >= lo) & (shape.points[:, 2] <= hi)]
        if len(band) < 4:
            continue
        if i == len(bands) - 1 and np.any(band[:, :2].max(axis=0) - band[:, :2].min(axis=0) > 0.03):
            continue  # the top is not a knob (a bowl's rim, sparse mesh vertices): no pinch
        narrow = geo.narrow_axis(band)
        for offset in (0.0, 0.01, -0.01, 0.02, -0.02, 0.03, -0.03, 0.04, -0.04):
            for turn in (0.0, 15.0, -15.0, 30.0, -30.0, 45.0, -45.0):
                closing = _rotated(narrow, turn)
                c, p = band[:, :2] @ closing, band[:, :2] @ np.array([-closing[1], closing[0]])
                if c.max() - c.min() >= MAX_GRASP_WIDTH:
                    continue
                perp = np.array([-closing[1], closing[0]])
                if offset and abs(offset) > (p.max() - p.min()) / 2 - 0.012:
                    continue
                xy = closing * (c.max() + c.min()) / 2 + perp * ((p.max() + p.min()) / 2 + offset)
                pos = np.array([xy[0], xy[1], z])
                if _unlike(pos, closing, avoid) and _gripper_clear(obstacles, pos, closing):
                    return Grasp(pos, closing, "centre")
    # Too wide (a bowl, a mug, a plate) or blocked: the fingers straddle the rim.
    centre = shape.rim_center()
    candidates = []
    for deg in range(0, 360, 20):
        d = np.array([np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))])
        r = shape.reach_along(centre, d)
        xy = centre + d * (r - 0.012)
        pos = np.array([xy[0], xy[1], max(shape.bottom + 0.01, shape.top - 0.02)])
        # The outer finger must miss the object itself too (a mug's handle).
        outer = pos + np.array([*(d * (FINGER_REACH + 0.005)), 0.02])
        if geo.count_inside_box(shape.points, outer, np.eye(3), np.array([0.01, 0.012, 0.03])) > 0:
            continue
        if not _unlike(pos, d, avoid) or not _gripper_clear(obstacles, pos, d):
            continue
        candidates.append((float(np.linalg.norm(xy - arm_pos[:2])), deg, Grasp(pos, d, "rim")))
    if not candidates:
        raise ExpertNoGrasp(f"no collision-free grasp of {name}")
    return min(candidates, key=lambda c: (c[0], c[1]))[2]


def _holding(scene: Scene, name: str, z_before: float) -> bool:
    fingers = scene.env.sim.data.qpos[scene.env.robots[0]._ref_gripper_joint_pos_indexes]
    return bool(scene.body_pos(name)[2] > z_before + 0.015 and abs(fingers[0] - fingers[1]) > 0.004)


def _place_target(scene: Scene, target: str, carried: str) -> tuple[np.ndarray, float]:
    """Where the carried object's body origin should end up (XY) and the top surface below it."""
    env = scene.env
    if target in env.object_sites_dict:
        sid = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_SITE, target)
        xy = np.array(scene.data.site_xpos[sid][:2])
        size = np.asarray(env.object_sites_dict[target].size, dtype=np.float64)
        surface = float(scene.data.site_xpos[sid][2])
        parent = env.object_states_dict[target].parent_name
        if parent in scene.bodies:
            pts = scene.shape(parent).points
            near = pts[np.all(np.abs(pts[:, :2] - xy) <= np.maximum(size[:2], 0.02), axis=1)]
            if env.object_sites_dict[target].joints:
                # A drawer's region: what counts is its floor, not the cabinet above it.
                centre_z = float(scene.data.site_xpos[sid][2])
                near = near[np.abs(near[:, 2] - centre_z) <= size[2]]
            if len(near):
                surface = max(surface, float(near[:, 2].max()))
        return _free_spot(scene, xy, size, surface, carried), surface
    pts = scene.shape(target).points
    return scene.body_pos(target)[:2], float(pts[:, 2].max())


def _free_spot(scene: Scene, centre: np.ndarray, size: np.ndarray, surface: float, carried: str) -> np.ndarray:
    """The point of a region, nearest its centre, where the carried object's footprint meets no
    other object standing on the region (two moka pots on one stove)."""
    # Fixtures are never in the way of their own regions (the stove under its cook region).
    pts = scene.others(carried, *scene.env.fixtures_dict)
    shape = scene.shape(carried)
    radius = float(np.linalg.norm(shape.hi[:2] - shape.lo[:2])) / 2 * 0.8
    above = pts[pts[:, 2] > surface + 0.01]
    grid = [centre + np.array([dx, dy]) * size[:2] for dx in np.linspace(-0.8, 0.8, 9) for dy in np.linspace(-0.8, 0.8, 9)]
    if len(above) == 0:
        return centre
    clearance = [float(np.min(np.linalg.norm(above[:, :2] - p, axis=1))) for p in grid]
    if clearance[int(np.argmin([np.linalg.norm(p - centre) for p in grid]))] > radius:
        return centre
    # Crowded: the spot farthest from everything already there (ties: nearest the centre).
    best = max(range(len(grid)), key=lambda i: (round(clearance[i], 3), -float(np.linalg.norm(grid[i] - centre))))
    return grid[best]


def _path_top(scene: Scene, start: np.ndarray, end: np.ndarray, *exclude: str) -> float:
    """The highest obstacle point within 8 cm of the straight path between two XY points."""
    pts = scene.others(*exclude)
    if len(pts) == 0:
        return 0.0
    seg = end - start
    t = np.clip(((pts[:, :2] - start) @ seg) / max(float(seg @ seg), 1e-9), 0.0, 1.0)
    dist = np.linalg.norm(pts[:, :2] - (start + t[:, None] * seg), axis=1)
    near = pts[dist < 0.08]
    return float(near[:, 2].max()) if len(near) else 0.0


HAND_CLEARANCE = 0.08  # fingertips to the bottom of the hand, plus a margin


def travel(arm: Arm, scene: Scene, dest: np.ndarray, yaw: float, gripper: float, min_z: float, *exclude: str) -> Iterator[np.ndarray]:
    """Up, across above everything on the way, and down to just above `dest`: a diagonal path
    would sweep the fingers through whatever stands between."""
    over = max(min_z, _path_top(scene, arm.pos[:2], dest[:2], *exclude) + HAND_CLEARANCE, dest[2] + 0.05)
    over = min(over, 1.45)
    yield from arm.run(Move(np.array([*arm.pos[:2], max(arm.pos[2], over)]), arm.yaw(), gripper, "approach", tol=0.02, max_steps=40))
    yield from arm.run(Move(np.array([dest[0], dest[1], max(arm.pos[2], over)]), yaw, gripper, "approach", tol=0.015, max_steps=100))
    yield from arm.run(Move(np.array([dest[0], dest[1], max(min_z, dest[2] + 0.05)]), yaw, gripper, "approach", tol=0.01, max_steps=60))


def pick_and_place(arm: Arm, scene: Scene, goal: Goal) -> Iterator[np.ndarray]:
    obj, target = goal.args
    slipped: list[Grasp] = []
    for attempt in range(2):
        try:
            # A grasp that slipped once slips again from nearly the same state (the expert is
            # deterministic): the retry takes another one if there is one.
            grasp = _fresh_grasp(scene, obj, arm.pos, slipped)
        except ExpertNoGrasp:
            if attempt == 0:
                raise  # whose failure that is, Expert decides (were there steps before?)
            raise ExpertGaveUp(f"grasp: {obj} slipped and then had no collision-free grasp") from None
        yaw = arm.closing_yaw(grasp.closing)
        shape = scene.shape(obj)
        yield from travel(arm, scene, grasp.pos, yaw, OPEN, shape.top + 0.06, obj)
        yield from arm.run(Move(grasp.pos, yaw, OPEN, "descend", tol=0.006, speed=0.6))
        z_before = float(scene.body_pos(obj)[2])
        yield from arm.hold(CLOSED, 12, "grasp")
        lift = arm.pos + np.array([0.0, 0.0, 0.10])
        yield from arm.run(Move(lift, yaw, CLOSED, "lift", tol=0.02, max_steps=60))
        if _holding(scene, obj, z_before):
            break
        slipped.append(grasp)
        yield from arm.hold(OPEN, 8, "grasp")
    else:
        raise ExpertGaveUp(f"grasp: {obj} slipped twice")
    offset = scene.body_pos(obj)[:2] - arm.pos[:2]
    hang = arm.pos[2] - scene.shape(obj).bottom
    xy, surface = _place_target(scene, target, obj)
    goal_xy = xy - offset
    carry_z = max(_path_top(scene, arm.pos[:2], goal_xy, obj), surface) + hang + CLEARANCE
    carry_z = min(max(carry_z, arm.pos[2]), 1.45)
    yield from arm.run(Move(np.array([*arm.pos[:2], carry_z]), yaw, CLOSED, "lift", tol=0.02, max_steps=60))
    yield from arm.run(Move(np.array([*goal_xy, carry_z]), yaw, CLOSED, "move", tol=0.01, max_steps=160))
    release_z = surface + hang + (0.03 if goal.predicate == "in" else 0.015)
    yield from arm.run(Move(np.array([*goal_xy, release_z]), yaw, CLOSED, "lower", tol=0.006, speed=0.5))
    yield from arm.hold(OPEN, 10, "release")
    yield from arm.run(Move(arm.pos + np.array([0.0, 0.0, 0.08]), yaw, OPEN, "retreat", tol=0.02, max_steps=40))


def _joint_body_points(scene: Scene, art: Articulation) -> np.ndarray:
    body = int(scene.model.jnt_bodyid[art.joint])
    return geo.body_points(scene.model, scene.data, geo.subtree(scene.model, body))


def slide(arm: Arm, scene: Scene, goal: Goal, art: Articulation) -> Iterator[np.ndarray]:
    """Drawers: grasp the handle from the front and pull to open; push the front to close."""
    axis = np.array(scene.data.xaxis[art.joint])
    delta = art.target_q - art.q(scene.data)
    motion = axis * np.sign(delta)  # the direction the drawer has to travel
    pts = _joint_body_points(scene, art)
    along = pts @ motion
    flat = motion[:2] / max(np.linalg.norm(motion[:2]), 1e-9)
    if goal.predicate == "open":
        handle = pts[along > along.max() - 0.015]  # what sticks out furthest in the pull direction
        yield from _pull(arm, scene, handle.mean(axis=0), motion, flat, abs(delta))
        return
    face = pts[along < along.min() + 0.015]
    start = face.mean(axis=0) - motion * 0.03
    yaw = arm.closing_yaw(np.array([-flat[1], flat[0]]))
    # The hand is wider than the fingertips and would meet the cabinet's face first: lean the
    # fingertips forward, before touching the drawer.
    lean = leaning(yaw, motion, np.deg2rad(40))
    yield from travel(arm, scene, start, yaw, CLOSED, start[2] + 0.1)
    yield from arm.run(Move(start + np.array([0.0, 0.0, 0.05]), yaw, CLOSED, "approach", tol=0.01, max_steps=40, lean=lean))
    yield from arm.run(Move(start, yaw, CLOSED, "descend", tol=0.006, speed=0.5, lean=lean))
    end = start + motion * (abs(delta) + 0.02)
    yield from arm.run(Move(end, yaw, CLOSED, "push", tol=0.005, max_steps=150, speed=0.5, stall_steps=20, lean=lean))
    yield from arm.run(Move(arm.pos + np.array([0.0, 0.0, 0.08]), yaw, CLOSED, "retreat", tol=0.02, max_steps=40))


def _pull(arm: Arm, scene: Scene, handle: np.ndarray, motion: np.ndarray, flat: np.ndarray, distance: float) -> Iterator[np.ndarray]:
    """Gripper horizontal, pointing at the cabinet, fingers closing vertically on the handle bar:
    from above, the fingers would have to pass between the bar and the drawer face."""
    yaw, pose = facing(-flat)
    out = np.array([*flat, 0.0])
    front = handle + out * 0.10
    yield from travel(arm, scene, front + np.array([0.0, 0.0, 0.06]), yaw, OPEN, front[2] + 0.06)
    for rot in waypoints(down_orientation(yaw), pose, 4):
        yield from arm.run(Move(front, yaw, OPEN, "approach", tol=0.02, max_steps=30, lean=rot))
    yield from arm.run(Move(front, yaw, OPEN, "approach", tol=0.01, max_steps=40, lean=pose))
    yield from arm.run(Move(handle + out * 0.004, yaw, OPEN, "descend", tol=0.005, speed=0.4, max_steps=80, lean=pose))
    yield from arm.hold(CLOSED, 12, "grasp")
    end = arm.pos + np.array([*(flat * (distance + 0.02)), 0.0])
    yield from arm.run(Move(end, yaw, CLOSED, "pull", tol=0.005, max_steps=150, speed=0.5, stall_steps=20, lean=pose))
    yield from arm.hold(OPEN, 8, "release")
    yield from arm.run(Move(arm.pos + out * 0.06, yaw, OPEN, "retreat", tol=0.01, max_steps=40, lean=pose))
    for rot in waypoints(pose, down_orientation(yaw), 3):
        yield from arm.run(Move(arm.pos + np.array([0.0, 0.0, 0.02]), yaw, OPEN, "retreat", tol=0.02, max_steps=25, lean=rot))


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """`v` rotated by `angle` about the unit `axis`."""
    return exp_rotation(axis * angle) @ v


def _hinge_frame(scene: Scene, art: Articulation) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    """A hinge's axis, anchor, the sense of rotation towards the target, the moving part's points
    and each point's distance from the axis."""
    axis = np.array(scene.data.xaxis[art.joint])
    anchor = np.array(scene.data.xanchor[art.joint])
    sign = float(np.sign(art.target_q - art.q(scene.data)))
    pts = _joint_body_points(scene, art)
    rel = pts - anchor
    radius = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
    return axis, anchor, sign, pts, radius


def hinge(arm: Arm, scene: Scene, goal: Goal, art: Articulation) -> Iterator[np.ndarray]:
    """Doors and knobs: push the part furthest from the hinge along its arc with a closed gripper."""
    axis, anchor, sign, pts, radius = _hinge_frame(scene, art)
    edge = pts[radius > radius.max() * 0.85]
    contact = edge.mean(axis=0)
    contact[2] = (edge[:, 2].min() + edge[:, 2].max()) / 2
    r = contact - anchor
    tangent = sign * np.cross(axis, r)
    tangent /= max(np.linalg.norm(tangent), 1e-9)
    start = contact - tangent * 0.035
    yaw = arm.closing_yaw(tangent[:2] / max(np.linalg.norm(tangent[:2]), 1e-9))
    hover = np.array([start[0], start[1], max(float(pts[:, 2].max()), start[2]) + 0.06])
    yield from arm.run(Move(np.array([*arm.pos[:2], max(arm.pos[2], hover[2])]), arm.yaw(), CLOSED, "approach", tol=0.02, max_steps=40))
    yield from arm.run(Move(hover, yaw, CLOSED, "approach", tol=0.01))
    yield from arm.run(Move(start, yaw, CLOSED, "descend", tol=0.006, speed=0.5))
    arm.phase = "push"
    for _ in range(200):
        if goal.holds(scene.env):
            break
        here = arm.pos
        ahead = anchor + _rotate(here - anchor, axis, sign * 0.25)
        ahead[2] = start[2]
        arm.steps += 1
        yield arm.action(ahead, yaw, CLOSED, speed=0.5)
    yield from arm.run(Move(arm.pos + np.array([0.0, 0.0, 0.08]), yaw, CLOSED, "retreat", tol=0.02, max_steps=40))


KNOB_RADIUS = 0.06  # a hinged part smaller than this is turned by its grip, not pushed


def is_knob(scene: Scene, art: Articulation) -> bool:
    return bool(_hinge_frame(scene, art)[4].max() < KNOB_RADIUS)


def knob(arm: Arm, scene: Scene, goal: Goal, art: Articulation) -> Iterator[np.ndarray]:
    """Stove knobs and faucets: grasp the highest part (the grip) and turn the wrist about the
    knob's axis, the grip centre following its arc."""
    axis, anchor, sign, pts, _ = _hinge_frame(scene, art)
    grip = pts[pts[:, 2] > pts[:, 2].max() - 0.025]
    closing = geo.narrow_axis(grip)
    perp = np.array([-closing[1], closing[0]])
    c, p = grip[:, :2] @ closing, grip[:, :2] @ perp
    centre_xy = closing * (c.max() + c.min()) / 2 + perp * (p.max() + p.min()) / 2
    z = float(grip[:, 2].max()) - 0.015
    centre = np.array([centre_xy[0], centre_xy[1], z])
    yaw0 = arm.closing_yaw(closing)
    hover = centre + np.array([0.0, 0.0, 0.08])
    yield from arm.run(Move(np.array([*arm.pos[:2], max(arm.pos[2], hover[2])]), arm.yaw(), OPEN, "approach", tol=0.02, max_steps=40))
    yield from arm.run(Move(hover, yaw0, OPEN, "approach", tol=0.01))
    yield from arm.run(Move(centre, yaw0, OPEN, "descend", tol=0.005, speed=0.5))
    yield from arm.hold(CLOSED, 12, "grasp")
    q0 = art.q(scene.data)
    arm.phase = "turn"
    for _ in range(150):
        if goal.holds(scene.env):
            break
        turned = abs(art.q(scene.data) - q0) + 0.3
        target = anchor + _rotate(centre - anchor, axis, sign * turned)
        target[2] = z
        arm.steps += 1
        yield arm.action(target, yaw0 + sign * turned * float(np.sign(axis[2]) or 1.0), CLOSED, speed=0.5)
    yield from arm.hold(OPEN, 10, "release")
    yield from arm.run(Move(arm.pos + np.array([0.0, 0.0, 0.08]), arm.yaw(), OPEN, "retreat", tol=0.02, max_steps=40))
