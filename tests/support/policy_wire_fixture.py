"""Writes tests/fixtures/policy_wire.json: one openpi request and reply encoded by the real
openpi-client package's msgpack_numpy, for a fixed observation. The Rust golden tests build the
same observation and must produce the same bytes. (StarVLA's and GR00T's golden bytes come from
those projects' own client and server code: tests/fixtures/peers/README.md.)

Usage: .venv/bin/python tests/support/policy_wire_fixture.py
"""

from __future__ import annotations

import json
import os

import numpy as np
from openpi_client import msgpack_numpy
from robosuite.utils.transform_utils import quat2axisangle

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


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

    with open(os.path.join(ROOT, "tests/fixtures/policy_wire.json"), "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main()
