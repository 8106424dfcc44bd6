"""Applies the harness's own perturbations (fomo-plus) to a LIBERO scene after its init state is set.

The parameters are drawn in Rust (harness/core/src/perturb/native.rs) from the run seed and arrive in the
`reset` request; this module only writes them into the MuJoCo model and state, and reports what it
did (which object moved where, which camera, which joints) so the journal records the realised
perturbation. Sensor noise and instruction rewrites never reach the simulator: Rust applies them.

Feasibility rules (docs/perturbations.md): a layout displacement must keep the object inside the
area the task's objects already occupy (so it stays reachable), must not create a contact with
another object, and must not complete the goal by itself; a draw that breaks a rule is retried along
other directions, and if none works the episode fails with `perturbation_infeasible` (an error, not a
task failure).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from collections.abc import Callable
from typing import Any

import numpy as np
from .simtypes import SimEnv, SimObject


class PerturbationInfeasible(Exception):
    pass


@dataclass
class Applied:
    details: dict[str, Any] = field(default_factory=dict)
    # Background textures to upload to the GL context once it exists: texture id -> pixels.
    textures: dict[int, np.ndarray] = field(default_factory=dict)


def _rot(axis: np.ndarray, deg: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    a = math.radians(deg)
    x, y, z = axis
    c, s, C = math.cos(a), math.sin(a), 1 - math.cos(a)
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


def _movable_objects(env: SimEnv) -> dict[str, int]:
    """Object name -> qpos address of its free joint."""
    import mujoco

    model = env.sim.model._model
    out = {}
    for name, obj in env.env.objects_dict.items():
        for joint in getattr(obj, "joints", []):
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
            if jid >= 0 and model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_FREE:
                out[name] = int(model.jnt_qposadr[jid])
    return out


def camera(env: SimEnv, spec: dict[str, Any]) -> dict[str, Any]:
    import mujoco

    model, data = env.sim.model._model, env.sim.data._data
    name = spec["name"]
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cid < 0:
        raise PerturbationInfeasible(f"camera {name!r} is not in this scene")
    if model.cam_bodyid[cid] != 0:
        raise PerturbationInfeasible(f"camera {name!r} is attached to a moving body; only world cameras are perturbed")
    pos = np.array(data.cam_xpos[cid])
    rot = np.array(data.cam_xmat[cid]).reshape(3, 3)
    # Pivot: where the optical axis (-z of the camera frame) meets the plane the objects rest on.
    objects = _movable_objects(env)
    table_z = float(np.mean([data.qpos[a + 2] for a in objects.values()])) if objects else 0.9
    view = -rot[:, 2]
    t = (table_z - pos[2]) / view[2] if abs(view[2]) > 1e-6 else 1.0
    pivot = pos + max(t, 0.1) * view
    r = _rot(np.array([0.0, 0.0, 1.0]), spec["azimuth_deg"])
    side = np.cross(np.array([0.0, 0.0, 1.0]), pos - pivot)
    if np.linalg.norm(side) > 1e-9:
        r = _rot(side, spec["elevation_deg"]) @ r
    new_pos = pivot + spec["distance_scale"] * (r @ (pos - pivot))
    new_rot = r @ rot
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, new_rot.flatten())
    model.cam_pos[cid] = new_pos
    model.cam_quat[cid] = quat
    model.cam_fovy[cid] = float(model.cam_fovy[cid] + spec["fovy_delta_deg"])
    return {"camera": name, "pivot": pivot.round(4).tolist(), "position": new_pos.round(4).tolist(), "fovy": float(model.cam_fovy[cid])}


def light(env: SimEnv, spec: dict[str, Any]) -> dict[str, Any]:
    model = env.sim.model._model
    color = np.array(spec["color"])
    model.light_diffuse[:] = np.clip(model.light_diffuse * spec["diffuse_scale"] * color, 0.0, 1.0)
    model.light_specular[:] = np.clip(model.light_specular * spec["diffuse_scale"], 0.0, 1.0)
    tilt = _rot(np.array([1.0, 0.0, 0.0]), spec["direction_deg"])
    model.light_dir[:] = model.light_dir @ tilt.T
    model.vis.headlight.ambient[:] = np.clip(np.array(model.vis.headlight.ambient) + spec["ambient_delta"], 0.0, 1.0)
    model.light_castshadow[:] = 1 if spec["shadows"] else model.light_castshadow
    return {
        "lights": int(model.nlight),
        "diffuse": model.light_diffuse.round(4).tolist(),
        "headlight_ambient": [round(float(x), 4) for x in model.vis.headlight.ambient],
    }


_SURFACES = {"floor": ("floorplane", "texplane"), "wall": ("walls_mat", "tex-wall"), "table": ("table_mat", "tex-table")}


def _pattern(kind: str, h: int, w: int, rng: np.random.Generator, contrast: float) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    period = int(rng.integers(16, 64))
    if kind == "checker":
        base = ((yy // period + xx // period) % 2).astype(np.float64)
    elif kind == "stripes":
        base = ((xx + yy) // period % 2).astype(np.float64)
    else:  # smooth value noise
        small = rng.random((h // period + 2, w // period + 2))
        base = np.kron(small, np.ones((period, period)))[:h, :w]
    colors = rng.random((2, 3))
    img = colors[0] * (1 - base[..., None]) + colors[1] * base[..., None]
    return 0.5 + contrast * (img - 0.5)


def background(env: SimEnv, spec: dict[str, Any]) -> Applied:
    import mujoco

    model = env.sim.model._model
    applied = Applied()
    changed = []
    rng = np.random.default_rng(int(spec["texture_seed"]))
    for surface, (mat_name, tex_name) in _SURFACES.items():
        rgba = spec.get(f"{surface}_rgba")
        mid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, mat_name)
        if rgba is not None and mid >= 0:
            model.mat_rgba[mid] = rgba
            changed.append(mat_name)
        tid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, tex_name)
        if spec.get("texture") and tid >= 0 and model.tex_nchannel[tid] == 3:
            h, w = int(model.tex_height[tid]), int(model.tex_width[tid])
            adr = int(model.tex_adr[tid])
            old = model.tex_data[adr : adr + h * w * 3].reshape(h, w, 3).astype(np.float64) / 255.0
            mix = spec["texture_mix"]
            new = (1 - mix) * old + mix * _pattern(spec["texture"], h, w, rng, 1.0)
            pixels = np.clip(new * 255.0, 0, 255).astype(np.uint8)
            model.tex_data[adr : adr + h * w * 3] = pixels.reshape(-1)
            applied.textures[tid] = pixels
            changed.append(tex_name)
    applied.details = {"changed": changed, "texture": spec.get("texture")}
    return applied


def robot(env: SimEnv, spec: dict[str, Any]) -> dict[str, Any]:
    sim = env.sim
    r = env.env.robots[0]
    idx = r._ref_joint_pos_indexes
    offset = np.asarray(spec["joint_offset"], dtype=np.float64)
    if offset.shape != (len(idx),):
        raise PerturbationInfeasible(f"robot offset has {offset.shape} values for {len(idx)} arm joints")
    model = sim.model._model
    lo, hi = [], []
    for jname in r.robot_model.joints:
        jid = sim.model.joint_name2id(jname)
        lo.append(model.jnt_range[jid][0] if model.jnt_limited[jid] else -np.inf)
        hi.append(model.jnt_range[jid][1] if model.jnt_limited[jid] else np.inf)
    before = np.array(sim.data.qpos[idx])
    after = np.clip(before + offset, np.array(lo) + 1e-3, np.array(hi) - 1e-3)
    sim.data.qpos[idx] = after
    sim.data.qvel[r._ref_joint_vel_indexes] = 0.0
    return {"joints_before": before.round(5).tolist(), "joints_after": after.round(5).tolist()}


def _contacts_of(env: SimEnv, body_names: set[str]) -> list[str]:
    """Contacts between the given objects and anything but the surfaces they rest on."""
    import mujoco

    model, data = env.sim.model._model, env.sim.data._data
    mujoco.mj_forward(model, data)
    hits = []
    for i in range(data.ncon):
        c = data.contact[i]
        b1 = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.body_rootid[model.geom_bodyid[c.geom1]]) or ""
        b2 = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.body_rootid[model.geom_bodyid[c.geom2]]) or ""
        mine = [b for b in (b1, b2) if any(b.startswith(n) for n in body_names)]
        other = [b for b in (b1, b2) if b not in mine]
        if mine and other and c.dist < -1e-3 and not any(k in other[0] for k in ("table", "floor", "world")):
            hits.append(f"{mine[0]}~{other[0]}")
        elif mine and not other and c.dist < -1e-3 and len({b1, b2}) == 2:
            hits.append(f"{b1}~{b2}")
    return hits


DISTRACTOR_PREFIX = "fomo_distractor_"


def with_distractors(bddl_text: str, spec: dict[str, Any]) -> tuple[str, list[str]]:
    """The BDDL text with `spec["distractors"]` extra objects appended to `(:objects ...)`, of the
    first categories in `distractor_categories` the scene does not already have; and their names."""
    import re

    m = re.search(r"\(:objects(.*?)\n\s*\)", bddl_text, re.S)
    if m is None:
        raise PerturbationInfeasible("the task's BDDL file has no (:objects ...) block")
    present = set(re.findall(r"-\s+(\w+)", m.group(1)))
    fresh = [c for c in spec.get("distractor_categories", []) if c not in present]
    count = int(spec.get("distractors", 0))
    if len(fresh) < count:
        raise PerturbationInfeasible(f"no {count} distractor categories absent from the scene")
    names = [f"{DISTRACTOR_PREFIX}{i + 1}" for i in range(count)]
    lines = "".join(f"\n    {n} - {c}" for n, c in zip(names, fresh, strict=False))
    return bddl_text[: m.end(1)] + lines + bddl_text[m.end(1) :], names


def extend_state(env: SimEnv, state: np.ndarray, names: list[str]) -> np.ndarray:
    """A base task's flattened state [time, qpos, qvel] with the distractors' free joints inserted
    where the new model has them (their pose as reset() left it, velocity zero)."""
    import mujoco

    model = env.sim.model._model
    segments = []  # (qpos address, dof address, name)
    for name in names:
        for joint in env.env.objects_dict[name].joints:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
            segments.append((int(model.jnt_qposadr[jid]), int(model.jnt_dofadr[jid])))
    nq0, nv0 = model.nq - 7 * len(segments), model.nv - 6 * len(segments)
    if state.shape[0] != 1 + nq0 + nv0:
        raise PerturbationInfeasible(f"init state has {state.shape[0]} values, the scene without distractors needs {1 + nq0 + nv0}")
    qpos, qvel = list(state[1 : 1 + nq0]), list(state[1 + nq0 :])
    current = np.array(env.sim.data.qpos)
    for qadr, dadr in sorted(segments):
        qpos[qadr:qadr] = list(current[qadr : qadr + 7])
        qvel[dadr:dadr] = [0.0] * 6
    return np.concatenate([[state[0]], qpos, qvel])


def _axis_quat(axis: str, angle: float) -> np.ndarray:
    q = np.zeros(4)
    q[0] = math.cos(angle / 2)
    q[1 + "xyz".index(axis)] = math.sin(angle / 2)
    return q


def _upright_quat(obj: SimObject) -> np.ndarray:
    """The orientation LIBERO's placement samplers give an object (its `rotation` about
    `rotation_axis`, lower bound of the range), as a (w, x, y, z) quaternion."""
    import mujoco

    rotation = getattr(obj, "rotation", None)
    if rotation is None:
        return np.array([1.0, 0.0, 0.0, 0.0])
    items = rotation.items() if isinstance(rotation, dict) else [(getattr(obj, "rotation_axis", "z") or "z", rotation)]
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    for axis, value in items:
        angle = float(min(value)) if isinstance(value, (tuple, list)) else float(value)
        out = np.zeros(4)
        mujoco.mju_mulQuat(out, _axis_quat(axis, angle), quat)
        quat = out
    return quat


def _place_distractors(env: SimEnv, spec: dict[str, Any], objects: dict[str, int], lo: np.ndarray, hi: np.ndarray) -> list[dict[str, Any]]:
    """Puts each distractor on the table at the first candidate point (normalized to the area the
    task's objects occupy) that touches nothing and keeps 8 cm from every object of interest."""
    data = env.sim.data
    names = sorted(n for n in objects if n.startswith(DISTRACTOR_PREFIX))
    if not names:
        return []
    scene = {n: a for n, a in objects.items() if not n.startswith(DISTRACTOR_PREFIX)}
    tops = [data.qpos[a + 2] + env.env.objects_dict[n].bottom_offset[2] for n, a in scene.items()]
    table_z = float(min(tops))
    interest = [objects[n] for n in env.env.obj_of_interest if n in scene]
    placed = []
    points = iter(spec.get("distractor_points", []))
    for name in names:
        a = objects[name]
        for u, v in points:
            xy = lo + (hi - lo) * np.array([u, v])
            if any(np.linalg.norm(xy - np.array(data.qpos[i : i + 2])) < 0.08 for i in interest):
                continue
            data.qpos[a : a + 2] = xy
            data.qpos[a + 2] = table_z - env.env.objects_dict[name].bottom_offset[2] + 0.002
            data.qpos[a + 3 : a + 7] = _upright_quat(env.env.objects_dict[name])
            if not _contacts_of(env, {name}):
                placed.append({"name": name, "category": env.env.objects_dict[name].category_name, "xy": xy.round(4).tolist()})
                break
        else:
            raise PerturbationInfeasible(f"no free spot on the table for {name} away from the goal's objects")
    return placed


def layout(env: SimEnv, spec: dict[str, Any]) -> dict[str, Any]:
    data = env.sim.data
    everything = _movable_objects(env)
    objects = {n: a for n, a in everything.items() if not n.startswith(DISTRACTOR_PREFIX)}
    if not objects:
        raise PerturbationInfeasible("no movable object in this scene")
    interest = [n for n in env.env.obj_of_interest if n in objects]
    # The goal's first movable object is the one the robot manipulates (BDDL lists it first);
    # articulated goals (drawers, stoves) have none, and one of the scene's objects moves instead.
    others = sorted(objects)
    targets = interest[:1] or [others[int(spec.get("fallback_index", 0)) % len(others)]]
    xy = np.array([[data.qpos[a], data.qpos[a + 1]] for a in objects.values()])
    lo, hi = xy.min(axis=0) - 0.05, xy.max(axis=0) + 0.05
    saved = np.array(data.qpos)
    dist = float(spec["displacement_m"])
    tried = []
    for k in range(int(spec.get("tries", 12))):
        angle = math.radians(spec["direction_deg"] + 360.0 * k / int(spec.get("tries", 12)))
        d = dist * np.array([math.cos(angle), math.sin(angle)])
        data.qpos[:] = saved
        for name in targets:
            a = objects[name]
            data.qpos[a : a + 2] += d
        moved = np.array([[data.qpos[objects[n]], data.qpos[objects[n] + 1]] for n in targets])
        if np.any(moved < lo) or np.any(moved > hi):
            tried.append("leaves the reachable area")
            continue
        hits = _contacts_of(env, set(targets))
        if hits:
            tried.append("collides: " + ", ".join(sorted(set(hits))[:3]))
            continue
        if env.env._check_success():
            tried.append("completes the goal")
            continue
        distractors = _place_distractors(env, spec, everything, lo, hi)
        return {
            "moved": targets,
            "offset_m": d.round(4).tolist(),
            "direction_deg": round(math.degrees(angle) % 360.0, 2),
            "tries": k + 1,
            "distractors": distractors,
        }
    data.qpos[:] = saved
    raise PerturbationInfeasible(f"no displacement of {dist:.3f} m for {targets} is feasible: " + "; ".join(tried))


# The families whose function changes the scene in place and returns what it did, by the name the
# Rust engine (harness/core/src/perturb/native.rs) gives them in a `reset`'s perturbation. A new
# family is one function above and one line here. `background` returns textures too (below).
FAMILIES: dict[str, Callable[[SimEnv, dict[str, Any]], dict[str, Any]]] = {
    "camera": camera,
    "light": light,
    "robot": robot,
    "layout": layout,
}

# The other keys of a perturbation: its identity, `background` (below), and the families applied
# outside the scene (language: the prompt, in Rust; noise: to the images, in Rust).
NOT_SCENE_CHANGES = {"source", "family", "severity", "background", "language", "noise"}


def apply(env: SimEnv, spec: dict[str, Any]) -> Applied:
    """Applies every family present in `spec`; returns what was done."""
    import mujoco

    unknown = sorted(set(spec) - set(FAMILIES) - NOT_SCENE_CHANGES)
    if unknown:
        raise ValueError(f"unknown perturbation famil{'y' if len(unknown) == 1 else 'ies'} {', '.join(unknown)}")
    out = Applied()
    for family, fn in FAMILIES.items():
        if family in spec:
            out.details[family] = fn(env, spec[family])
    if "background" in spec:
        bg = background(env, spec["background"])
        out.details["background"] = bg.details
        out.textures.update(bg.textures)
    mujoco.mj_forward(env.sim.model._model, env.sim.data._data)
    return out
