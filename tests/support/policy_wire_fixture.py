"""Writes tests/fixtures/policy_wire.json: one request and one reply per policy-server protocol,
encoded by the reference codecs (the real openpi-client package's msgpack_numpy for openpi and
StarVLA; GR00T's MsgSerializer scheme, msgpack + np.save), for a fixed observation. The Rust
golden tests build the same observation and must produce the same bytes.

Usage: .venv/bin/python tests/support/policy_wire_fixture.py
"""

from __future__ import annotations

import json
import os
import sys

import msgpack
import numpy as np
from openpi_client import msgpack_numpy
from robosuite.utils.transform_utils import quat2axisangle

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "tests", "servers"))
from gr00t_server import encode as gr00t_encode  # noqa: E402  (GR00T's MsgSerializer scheme)


def observation(seed: int, instruction: str) -> dict:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    return {
        "instruction": instruction,
        "agentview": rng.integers(0, 256, size=(4, 4, 3), dtype=np.uint8),
        "robot0_eye_in_hand": rng.integers(0, 256, size=(4, 4, 3), dtype=np.uint8),
        "robot0_eef_pos": rng.normal(size=3),
        "robot0_eef_quat": q / np.linalg.norm(q),
        "robot0_gripper_qpos": rng.normal(size=2) * 0.04,
    }


def state(o: dict) -> np.ndarray:
    # openpi's and GR00T's LIBERO clients: eef pos + axis-angle (robosuite's own function) + fingers.
    return np.concatenate((o["robot0_eef_pos"], quat2axisangle(o["robot0_eef_quat"].copy()), o["robot0_gripper_qpos"]))


def main() -> None:
    obs = [observation(1, "put the bowl on the plate"), observation(2, "turn on the stove")]
    out: dict = {"observations": []}
    for o in obs:
        out["observations"].append(
            {
                "instruction": o["instruction"],
                "images": {k: o[k].tobytes().hex() for k in ("agentview", "robot0_eye_in_hand")},
                "proprio": {k: o[k].tolist() for k in ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")},
            }
        )

    o = obs[0]
    openpi_req = {
        "observation/image": o["agentview"],
        "observation/wrist_image": o["robot0_eye_in_hand"],
        "observation/state": state(o),
        "prompt": o["instruction"],
    }
    actions = np.linspace(-1, 1, 10 * 7, dtype=np.float32).reshape(10, 7)
    out["openpi"] = {
        "request": msgpack_numpy.packb(openpi_req).hex(),
        "reply": msgpack_numpy.packb({"actions": actions, "server_timing": {"infer_ms": 12.5}}).hex(),
        "actions": actions.astype(np.float64).tolist(),
    }

    starvla_req = {
        "examples": [{"image": [x["agentview"], x["robot0_eye_in_hand"]], "lang": x["instruction"]} for x in obs],
        "do_sample": False,
        "use_ddim": True,
        "num_ddim_steps": 10,
    }
    normalized = np.linspace(-1, 1, 2 * 8 * 7, dtype=np.float32).reshape(2, 8, 7)
    reply = {"status": "ok", "ok": True, "type": "inference_result", "request_id": "default", "data": {"normalized_actions": normalized}}
    out["starvla"] = {
        "request": msgpack_numpy.packb(starvla_req).hex(),
        "reply": msgpack_numpy.packb(reply).hex(),
        "normalized_actions": normalized.astype(np.float64).tolist(),
    }

    gr00t_obs = {
        "video.image": np.stack([x["agentview"] for x in obs])[:, None],
        "video.wrist_image": np.stack([x["robot0_eye_in_hand"] for x in obs])[:, None],
    }
    states = np.stack([state(x) for x in obs])
    offset = 0
    for key, n in [("state.x", 1), ("state.y", 1), ("state.z", 1), ("state.roll", 1), ("state.pitch", 1), ("state.yaw", 1), ("state.gripper", 2)]:
        gr00t_obs[key] = states[:, None, offset : offset + n].copy()
        offset += n
    gr00t_obs["annotation.human.action.task_description"] = [x["instruction"] for x in obs]
    gr00t_req = {"endpoint": "get_action", "data": {"observation": gr00t_obs, "options": None}}
    keys = ["action.x", "action.y", "action.z", "action.roll", "action.pitch", "action.yaw", "action.gripper"]
    action = {k: np.full((2, 16, 1), i / 10, dtype=np.float32) for i, k in enumerate(keys)}
    out["gr00t"] = {
        "request": msgpack.packb(gr00t_req, default=gr00t_encode).hex(),
        "reply": msgpack.packb([action, {}], default=gr00t_encode).hex(),
        "actions": np.concatenate([action[k] for k in keys], axis=-1).astype(np.float64).tolist(),
    }
    with open(os.path.join(ROOT, "tests/fixtures/policy_wire.json"), "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main()
