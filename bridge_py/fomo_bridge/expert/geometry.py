"""What the expert knows about the scene: collision geometry of bodies as world-frame point clouds.

Only collision geoms count (contype or conaffinity set): LIBERO objects carry detailed visual
meshes that the physics never sees, and a grasp has to fit what the physics sees.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


def body_id(model: mujoco.MjModel, name: str) -> int:
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if bid < 0:
        raise KeyError(f"no body named {name!r}")
    return int(bid)


def subtree(model: mujoco.MjModel, root: int) -> list[int]:
    """`root` and every body below it."""
    out = []
    for b in range(model.nbody):
        a = b
        while a > 0 and a != root:
            a = int(model.body_parentid[a])
        if a == root:
            out.append(b)
    return out


GRID_STEP = 0.01


def _box_grid(half: np.ndarray) -> np.ndarray:
    """Points filling a box at ~1 cm spacing: corners alone would let a finger box pass through the
    middle of a drawer's wall without containing any of them."""
    axes = [np.linspace(-h, h, int(np.clip(np.ceil(2 * h / GRID_STEP) + 1, 2, 16))) for h in half]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def geom_points(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> np.ndarray:
    """World-frame points that bound one geom: mesh vertices, or a grid filling a box or a
    primitive's bounding box (spheres, capsules and cylinders are over-approximated, which only
    makes the expert more careful)."""
    pos, mat = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)
    gtype = int(model.geom_type[g])
    size = model.geom_size[g]
    if gtype == mujoco.mjtGeom.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        start, n = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        local = model.mesh_vert[start : start + n].astype(np.float64)
    elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
        local = _box_grid(size)
    elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        local = _box_grid(np.array([size[0]] * 3))
    elif gtype in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
        half = size[1] + (size[0] if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0)
        local = _box_grid(np.array([size[0], size[0], half]))
    else:  # planes and height fields are the arena, never something to grasp
        return np.zeros((0, 3))
    return pos + local @ mat.T


def body_points(model: mujoco.MjModel, data: mujoco.MjData, bodies: list[int]) -> np.ndarray:
    chosen = set(bodies)
    clouds = [
        geom_points(model, data, g)
        for g in range(model.ngeom)
        if int(model.geom_bodyid[g]) in chosen and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]
    return np.concatenate(clouds) if clouds else np.zeros((0, 3))


@dataclass
class Shape:
    """A body's collision points and the numbers a grasp is planned from."""

    points: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def top(self) -> float:
        return float(self.hi[2])

    @property
    def bottom(self) -> float:
        return float(self.lo[2])

    def rim_center(self, band: float = 0.015) -> np.ndarray:
        """XY centre of the points near the top: a bowl's or mug's opening, not its handle."""
        top_band = self.points[self.points[:, 2] > self.top - band]
        return top_band[:, :2].mean(axis=0)

    def width_along(self, direction: np.ndarray) -> float:
        proj = self.points[:, :2] @ direction
        return float(proj.max() - proj.min())

    def reach_along(self, origin: np.ndarray, direction: np.ndarray, band: float = 0.015) -> float:
        """How far the top band extends from `origin` along `direction` (a rim's radius)."""
        top_band = self.points[self.points[:, 2] > self.top - band]
        return float(((top_band[:, :2] - origin) @ direction).max())


def shape_of(model: mujoco.MjModel, data: mujoco.MjData, bodies: list[int]) -> Shape:
    pts = body_points(model, data, bodies)
    if len(pts) == 0:
        raise ValueError("body has no collision geometry")
    return Shape(pts, pts.min(axis=0), pts.max(axis=0))


def narrow_axis(points: np.ndarray) -> np.ndarray:
    """Unit XY direction across which the footprint is narrowest (the closing direction of a
    centre grasp), searched over 5-degree steps: exact enough, and no PCA sign ambiguities."""
    best, best_w = np.array([1.0, 0.0]), np.inf
    xy = points[:, :2]
    for deg in range(0, 180, 5):
        a = np.deg2rad(deg)
        d = np.array([np.cos(a), np.sin(a)])
        p = xy @ d
        w = p.max() - p.min()
        if w < best_w - 1e-9:
            best, best_w = d, w
    return best


def count_inside_box(points: np.ndarray, center: np.ndarray, axes: np.ndarray, half: np.ndarray) -> int:
    """Points inside an oriented box (`axes` rows are its unit axes)."""
    if len(points) == 0:
        return 0
    local = (points - center) @ axes.T
    return int(np.all(np.abs(local) <= half, axis=1).sum())
