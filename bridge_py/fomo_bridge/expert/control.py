"""Turning "put the gripper there, pointing down, closing along this direction" into LIBERO's
OSC_POSE delta actions: proportional control on position and orientation, clipped to [-1, 1].

LIBERO's controller scales an action of 1 to 5 cm and 0.5 rad of motion target per step, relative
to the current end-effector pose, with rotations in the world frame; the gripper is -1 open,
+1 closed (the env convention, the same every policy emits).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import mujoco
import numpy as np
from ..simtypes import SimEnv

POS_SCALE = 0.05
ROT_SCALE = 0.5
OPEN, CLOSED = -1.0, 1.0


def down_orientation(yaw: float) -> np.ndarray:
    """Gripper pointing straight down with its closing axis (the grip site's x axis) at `yaw`."""
    x = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([x, np.cross(z, x), z])


def leaning(yaw: float, toward: np.ndarray, angle: float) -> np.ndarray:
    """`down_orientation(yaw)` tipped by `angle` about the closing axis so the fingertips lead
    towards `toward` (pushing a drawer shut: the hand then stays clear of the cabinet's face)."""
    down = down_orientation(yaw)
    for sign in (1.0, -1.0):
        tipped = exp_rotation(down[:, 0] * sign * angle) @ down
        if tipped[:, 2] @ toward > 0:
            return tipped
    return down


def exp_rotation(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation matrix of an axis-angle vector."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    a = rotvec / angle
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def facing(direction: np.ndarray) -> tuple[float, np.ndarray]:
    """Gripper pointing horizontally along `direction` with the fingers closing vertically (a
    horizontal drawer handle is grasped from the front). Returns the yaw of the straight-down
    pose to start from (closing axis along -direction) and the target: that pose tipped 90 degrees
    about the horizontal axis across `direction`, so the arm swings through a plain pitch instead
    of whatever shortest rotation would ask of the wrist."""
    d = np.array([direction[0], direction[1], 0.0])
    d /= max(float(np.linalg.norm(d)), 1e-9)
    yaw = float(np.arctan2(-d[1], -d[0]))
    down = down_orientation(yaw)
    pitch_axis = np.cross(np.array([0.0, 0.0, -1.0]), d)
    target = exp_rotation(pitch_axis * (np.pi / 2)) @ down
    return yaw, target


def waypoints(start: np.ndarray, end: np.ndarray, n: int) -> list[np.ndarray]:
    """Orientations evenly spaced along the rotation from `start` to `end` (both excluded, end included)."""
    rv = rotation_error(end, start)
    return [exp_rotation(rv * (k / n)) @ start for k in range(1, n + 1)]


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """World-frame axis-angle vector that takes `current` to `target`."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (target @ current.T).flatten())
    if quat[0] < 0:
        quat = -quat
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


@dataclass
class Move:
    """One motion segment: where to go and when it is finished."""

    pos: np.ndarray
    yaw: float
    gripper: float
    phase: str
    tol: float = 0.008
    max_steps: int = 120
    speed: float = 1.0
    stall_steps: int = 12  # pushing against something: stop once it no longer moves
    lean: np.ndarray | None = None  # a target orientation other than straight down (see leaning)


class Arm:
    """Reads the end effector from the simulator and produces actions towards a target."""

    def __init__(self, env: SimEnv) -> None:
        self.env = env
        self.data = env.sim.data._data
        self.site = env.robots[0].eef_site_id
        self.phase = "start"
        self.steps = 0

    @property
    def pos(self) -> np.ndarray:
        return np.array(self.data.site_xpos[self.site])

    @property
    def rot(self) -> np.ndarray:
        return np.array(self.data.site_xmat[self.site]).reshape(3, 3)

    def yaw(self) -> float:
        r = self.rot
        return float(np.arctan2(r[1, 0], r[0, 0]))

    def closing_yaw(self, direction: np.ndarray) -> float:
        """The yaw that closes along `direction` (either sign), the one nearer the current yaw."""
        base = float(np.arctan2(direction[1], direction[0]))
        now = self.yaw()
        best = min((base + k * np.pi for k in (-2, -1, 0, 1, 2)), key=lambda a: abs(a - now))
        return best

    def action(self, pos: np.ndarray, yaw: float, gripper: float, speed: float = 1.0, rot: np.ndarray | None = None) -> np.ndarray:
        target = down_orientation(yaw) if rot is None else rot
        dpos = np.clip((pos - self.pos) / POS_SCALE * 1.5, -speed, speed)
        drot = np.clip(rotation_error(target, self.rot) / ROT_SCALE * 1.5, -1.0, 1.0)
        return np.concatenate([dpos, drot, [gripper]])

    def run(self, move: Move) -> Iterator[np.ndarray]:
        """Yields actions until the target is reached, the arm stalls, or the step limit is hit."""
        self.phase = move.phase
        history: list[np.ndarray] = []
        for _ in range(move.max_steps):
            err = move.pos - self.pos
            target = down_orientation(move.yaw) if move.lean is None else move.lean
            rot_err = float(np.linalg.norm(rotation_error(target, self.rot)))
            if np.linalg.norm(err) < move.tol and rot_err < 0.08:
                return
            history.append(self.pos)
            if len(history) > move.stall_steps and np.linalg.norm(history[-1] - history[-1 - move.stall_steps]) < 0.002:
                return
            self.steps += 1
            yield self.action(move.pos, move.yaw, move.gripper, move.speed, move.lean)

    def hold(self, gripper: float, steps: int, phase: str) -> Iterator[np.ndarray]:
        """Stays put while the gripper opens or closes."""
        self.phase = phase
        pos, rot = self.pos, self.rot
        for _ in range(steps):
            self.steps += 1
            yield self.action(pos, 0.0, gripper, rot=rot)
