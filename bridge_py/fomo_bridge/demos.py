"""Demonstrations in LIBERO's HDF5 layout (the layout of LIBERO's released datasets, which
robomimic's SequenceDataset and LIBERO's own training code read):

    data                      attrs: env_name, env_args (JSON), problem_info (JSON), bddl_file_name,
                                     bddl_file_content, macros_image_convention, num_demos, total
    data/demo_0               attrs: num_samples, init_state, model_file
    data/demo_0/actions       (T, 7) float64, the env's OSC_POSE deltas and gripper -1/+1
    data/demo_0/states        (T, nstate) float64, flattened MuJoCo state before each action
    data/demo_0/robot_states  (T, 9): gripper qpos (2), eef pos (3), eef quat (4)
    data/demo_0/rewards, dones (T,) uint8, 1 at the last step only
    data/demo_0/obs/agentview_rgb, eye_in_hand_rgb  (T, H, W, 3) uint8, as rendered (OpenGL origin)
    data/demo_0/obs/ee_pos (T, 3), ee_ori (T, 3 axis-angle), ee_states (T, 6),
                    gripper_states (T, 2), joint_states (T, 7)

The worker buffers one episode (observation before each action, then the action) and writes it
to a part file when the orchestrator says the episode succeeded; `merge` then writes each task's
file with the demos numbered in the orchestrator's order. Which episodes become demos, and in
which order, is decided in Rust (harness/fomo-eval/src/demos.rs).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import h5py
import numpy as np
from .simtypes import SimEnv

# Simulator camera -> LIBERO dataset key.
CAMERA_KEYS = {"agentview": "agentview_rgb", "robot0_eye_in_hand": "eye_in_hand_rgb"}


@dataclass
class DemoBuffer:
    images: dict[str, list[np.ndarray]] = field(default_factory=dict)
    proprio: dict[str, list[np.ndarray]] = field(default_factory=dict)
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)

    def observe(self, images: dict[str, np.ndarray], proprio: dict[str, np.ndarray], state: np.ndarray) -> None:
        for cam, img in images.items():
            self.images.setdefault(cam, []).append(np.asarray(img, dtype=np.uint8))
        for key, value in proprio.items():
            self.proprio.setdefault(key, []).append(np.asarray(value, dtype=np.float64))
        self.states.append(np.asarray(state, dtype=np.float64))

    def act(self, action: np.ndarray) -> None:
        self.actions.append(np.asarray(action, dtype=np.float64))

    def __len__(self) -> int:
        return len(self.actions)


def write_part(path: str, key: str, buf: DemoBuffer, init_state: np.ndarray, model_xml: str, task_attrs: dict[str, str]) -> int:
    """One episode as group `data/<key>` of a part file (one file per episode: workers never share
    a file). Returns the number of samples."""
    # LIBERO's dataset scripts derive ee_ori with robosuite's own function, and so does this writer
    # (the harness's Rust copy, for policy-server states, is checked against it through
    # tests/support/policy_wire_fixture.py). Imported here: `merge` runs without the simulator.
    from robosuite.utils.transform_utils import quat2axisangle

    n = len(buf)
    if n == 0:
        raise ValueError("no steps were buffered for this demonstration")
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for k, v in task_attrs.items():
            data.attrs[k] = v
        g = data.create_group(key)
        obs = g.create_group("obs")
        for cam, frames in buf.images.items():
            obs.create_dataset(CAMERA_KEYS.get(cam, f"{cam}_rgb"), data=np.stack(frames[:n]), compression="gzip", compression_opts=4)
        grip = np.stack(buf.proprio["robot0_gripper_qpos"][:n])
        pos = np.stack(buf.proprio["robot0_eef_pos"][:n])
        quat = np.stack(buf.proprio["robot0_eef_quat"][:n])
        ori = np.stack([quat2axisangle(q.copy()) for q in quat])  # it clips w in place
        obs.create_dataset("gripper_states", data=grip)
        obs.create_dataset("joint_states", data=np.stack(buf.proprio["robot0_joint_pos"][:n]))
        obs.create_dataset("ee_pos", data=pos)
        obs.create_dataset("ee_ori", data=ori)
        obs.create_dataset("ee_states", data=np.hstack([pos, ori]))
        g.create_dataset("actions", data=np.stack(buf.actions))
        g.create_dataset("states", data=np.stack(buf.states[:n]))
        g.create_dataset("robot_states", data=np.hstack([grip, pos, quat]))
        last = np.zeros(n, dtype=np.uint8)
        last[-1] = 1
        g.create_dataset("rewards", data=last)
        g.create_dataset("dones", data=last)
        g.attrs["num_samples"] = n
        g.attrs["init_state"] = np.asarray(init_state, dtype=np.float64)
        g.attrs["model_file"] = model_xml
    return n


def merge(out: str, parts: list[tuple[str, str]]) -> dict:
    """Writes `out` with `data/demo_i` = the i-th (part file, key), copying the task's attributes
    from the first part. Returns {"num_demos", "total"}."""
    if not parts:
        raise ValueError("no demonstrations to merge")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    total = 0
    tmp = out + ".partial"
    with h5py.File(tmp, "w") as dst:
        data = dst.create_group("data")
        for i, (path, key) in enumerate(parts):
            with h5py.File(path, "r") as src:
                if i == 0:
                    for k, v in src["data"].attrs.items():
                        data.attrs[k] = v
                src.copy(src[f"data/{key}"], data, name=f"demo_{i}")
                total += int(src[f"data/{key}"].attrs["num_samples"])
        data.attrs["num_demos"] = len(parts)
        data.attrs["total"] = total
    os.replace(tmp, out)
    return {"num_demos": len(parts), "total": total}


def task_attrs(env: SimEnv, bddl_file: str, language: str, cameras: list[str], size: tuple[int, int]) -> dict[str, str]:
    """The dataset-level attributes LIBERO writes, from the live env."""
    problem_name = type(env).__name__.lower()
    env_kwargs = {
        "bddl_file_name": bddl_file,
        "robots": ["Panda"],
        "controller": "OSC_POSE",
        "camera_names": cameras,
        "camera_heights": size[0],
        "camera_widths": size[1],
        "control_freq": int(env.control_freq),
        "use_camera_obs": True,
    }
    with open(bddl_file, encoding="utf-8") as f:
        bddl = f.read()
    return {
        "env_name": problem_name,
        "env_args": json.dumps(
            {"type": 1, "env_name": problem_name, "problem_name": problem_name, "bddl_file": bddl_file, "env_kwargs": env_kwargs}
        ),
        "problem_info": json.dumps({"problem_name": problem_name, "domain_name": "robosuite", "language_instruction": language}),
        "bddl_file_name": bddl_file,
        "bddl_file_content": bddl,
        "macros_image_convention": "opengl",
    }
