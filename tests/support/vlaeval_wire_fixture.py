"""Writes tests/fixtures/peers/vlaeval/: messages encoded by vla-eval's own codec (PyPI vla-eval
0.8.0, `vla_eval.protocol.messages.pack_message`), for fixed inputs the Rust golden test rebuilds
(harness/policy/src/remote/vlaeval.rs): the client's HELLO, EPISODE_START, one OBSERVATION laid out
as vla-eval's LIBERO benchmark lays it out (images flipped upright, raw image encoding, the 8-d
`states` with vla-eval's own axis-angle; expected.json has the quat_no_antipodal variant), EPISODE_END, and a server's ACTION reply.
Timestamps are fixed at 1.5 so the bytes are reproducible.

Usage: .venv-vlaeval/bin/python tests/support/vlaeval_wire_fixture.py
"""

from __future__ import annotations

import json
import os

import numpy as np
from vla_eval.benchmarks.libero.benchmark import _quat_to_axisangle_robosuite
from vla_eval.protocol.messages import Message, MessageType, pack_message
from vla_eval.protocol.numpy_codec import set_image_format
from vla_eval.rotation import quat_to_axisangle

OUT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "fixtures", "peers", "vlaeval")


def pattern(b: int, value) -> np.ndarray:  # noqa: ANN001 (the same formulas as peer_fixtures.rs)
    y, x, c = np.meshgrid(np.arange(256, dtype=np.uint32), np.arange(256, dtype=np.uint32), np.arange(3, dtype=np.uint32), indexing="ij")
    return (value(x, y, c, np.uint32(b)) & 255).astype(np.uint8)


def agentview(b: int) -> np.ndarray:
    return pattern(b, lambda x, y, c, b: 7 * x + 13 * y + 59 * c + 31 * b + ((x ^ y) & 15) * 9)


def wrist(b: int) -> np.ndarray:
    return pattern(b, lambda x, y, c, b: 5 * x + 3 * y * y + 17 * c + 11 * b + ((x * y) >> 3))


# The proprio of the observation (also in vlaeval.rs's golden test); w < 0 so that vla-eval's
# antipodal flip matters.
EEF_POS = np.array([-0.1, 0.02, 1.15])
EEF_QUAT = np.array([0.9, -0.3, 0.1, -0.2])
EEF_QUAT = EEF_QUAT / np.linalg.norm(EEF_QUAT)
GRIPPER_QPOS = np.array([0.039, -0.038])
INSTRUCTION = "put the bowl on the plate"


def write(name: str, msg_type: MessageType, payload: dict, seq: int) -> None:
    with open(os.path.join(OUT, name), "wb") as f:
        f.write(pack_message(Message(type=msg_type, payload=payload, seq=seq, timestamp=1.5)))


def main() -> None:
    os.makedirs(OUT, exist_ok=True)
    set_image_format("raw")
    write("hello.msgpack", MessageType.HELLO, {"harness_version": "fomo-eval 0.1.0", "protocol_version": 1}, 1)
    task = {"name": INSTRUCTION, "suite": "libero_goal", "task_id": 3, "episode_idx": 2}
    write("episode_start.msgpack", MessageType.EPISODE_START, {"task": task}, 2)
    states = np.concatenate([EEF_POS, quat_to_axisangle(EEF_QUAT), GRIPPER_QPOS])
    obs = {"images": {"agentview": agentview(0), "wrist": wrist(0)}, "task_description": INSTRUCTION, "states": states}
    write("observation.msgpack", MessageType.OBSERVATION, obs, 3)
    # With the server's observation_params {"quat_no_antipodal": true}: robosuite's formula, in float32.
    robosuite = np.concatenate([EEF_POS, _quat_to_axisangle_robosuite(EEF_QUAT), GRIPPER_QPOS])
    expected = {"eef_quat": EEF_QUAT.tolist(), "states": states.tolist(), "states_quat_no_antipodal": robosuite.tolist()}
    with open(os.path.join(OUT, "expected.json"), "w") as f:
        json.dump(expected, f, indent=1)
        f.write("\n")
    write("episode_end.msgpack", MessageType.EPISODE_END, {"metrics": {"success": True}, "steps": 41, "elapsed_sec": 2.25}, 4)
    action = np.array([0.1, -0.2, 0.3, 0.01, -0.02, 0.03, -1.0], dtype=np.float32)
    write("action.msgpack", MessageType.ACTION, {"actions": action}, 3)
    write("error.msgpack", MessageType.ERROR, {"error": "observation_failed: RuntimeError: injected policy failure"}, 3)


if __name__ == "__main__":
    main()
