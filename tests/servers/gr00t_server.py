"""A policy server that speaks GR00T N1.6's protocol (gr00t/policy/server_client.py): ZeroMQ REP,
msgpack requests {"endpoint", "data", "api_token"?}, numpy arrays as {"__ndarray_class__": True,
"as_npy": <np.save bytes>}, endpoints ping / kill / get_action / reset / get_modality_config,
errors as {"error": str}.

Its policy checks the flat video./state./annotation. observation of GR00T's LIBERO sim wrapper and
answers {"action.x": [B, T, 1], ..., "action.gripper": [B, T, 1]} with an empty info dict.
"""

from __future__ import annotations

import io
import time

import msgpack
import numpy as np
import zmq

from common import Faults, announce, describe_array, fault_args, log_request, main_guard, require

HORIZON = 16
STATE = {"state.x": 1, "state.y": 1, "state.z": 1, "state.roll": 1, "state.pitch": 1, "state.yaw": 1, "state.gripper": 2}
ACTIONS = ["action.x", "action.y", "action.z", "action.roll", "action.pitch", "action.yaw", "action.gripper"]
LANG = "annotation.human.action.task_description"


def encode(obj):
    if isinstance(obj, np.ndarray):
        buf = io.BytesIO()
        np.save(buf, obj, allow_pickle=False)
        return {"__ndarray_class__": True, "as_npy": buf.getvalue()}
    return obj


def decode(obj):
    if isinstance(obj, dict) and "__ndarray_class__" in obj:
        return np.load(io.BytesIO(obj["as_npy"]), allow_pickle=False)
    return obj


def get_action(observation: dict, mode: str, options=None):
    b = len(observation[LANG])
    for key in ("video.image", "video.wrist_image"):
        v = observation[key]
        require(v.dtype == np.uint8 and v.shape == (b, 1, 256, 256, 3), f"{key}: {v.dtype} {v.shape}")
    for key, n in STATE.items():
        require(observation[key].shape == (b, 1, n), f"{key}: {observation[key].shape}")
    if mode == "fail":
        raise RuntimeError("injected policy failure")
    action = {k: np.zeros((b, HORIZON, 1), dtype=np.float32) for k in ACTIONS}
    action["action.gripper"][:] = -1.0
    action["action.z"][:] = 0.02
    if mode == "nan":
        action["action.y"][0, 1, 0] = np.nan
    if mode == "bad_shape":
        action["action.x"] = np.zeros((b, HORIZON + 1, 1), dtype=np.float32)
    return action, {}


def main(args) -> None:
    faults = Faults(args)
    ctx = zmq.Context()
    sock = ctx.socket(zmq.REP)
    port = args.port or sock.bind_to_random_port("tcp://127.0.0.1")
    if args.port:
        sock.bind(f"tcp://127.0.0.1:{port}")
    announce(port)
    while True:
        request = msgpack.unpackb(sock.recv(), object_hook=decode)
        try:
            endpoint = request.get("endpoint", "get_action")
            if endpoint == "ping":
                result = {"status": "ok", "message": "Server is running"}
            elif endpoint == "kill":
                sock.send(msgpack.packb({}, default=encode))
                return
            elif endpoint == "reset":
                result = {}
            elif endpoint == "get_modality_config":
                result = {}
            elif endpoint == "get_action":
                mode = faults.next()
                obs = request["data"]["observation"]
                log_request(args.log, {k: describe_array(v) if isinstance(v, np.ndarray) else v for k, v in obs.items()})
                if mode == "hang":
                    time.sleep(args.hang_seconds)
                result = get_action(mode=mode, **request["data"])
            else:
                raise ValueError(f"Unknown endpoint: {endpoint}")
            sock.send(msgpack.packb(result, default=encode))
        except Exception as e:
            sock.send(msgpack.packb({"error": str(e)}, default=encode))


if __name__ == "__main__":
    main_guard(lambda: main(fault_args(__doc__).parse_args()))
