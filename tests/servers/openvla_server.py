"""A policy server shaped like OpenVLA's and OpenVLA-OFT's `vla-scripts/deploy.py`, on the same
libraries (FastAPI on uvicorn, `json_numpy.patch()` so numpy arrays travel as json_numpy objects;
in .venv-openvla): `POST /act` with a JSON body, the action back as a json_numpy array, and the
JSON string "error" with status 200 when the model raises.

Its "model" checks the body OpenVLA's LIBERO client would send (`--oft`: OpenVLA-OFT's) and answers
deterministic actions with the gripper in [0, 1] as OpenVLA predicts it (0.8: open after the
client's normalize-and-invert). Faults (--fail-on, --nan-on, --hang-on) count requests; the log has
one line per request.
"""

from __future__ import annotations

import json_numpy

json_numpy.patch()

import argparse  # noqa: E402
import logging  # noqa: E402
import socket  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from typing import Any, Dict  # noqa: E402, UP035 (FastAPI reads this annotation as deploy.py writes it)

import numpy as np  # noqa: E402
import uvicorn  # noqa: E402
from fastapi import FastAPI  # noqa: E402
from fastapi.responses import JSONResponse  # noqa: E402

from common import Faults, announce, describe_array, fault_args, log_request, main_guard, require  # noqa: E402

OFT_CHUNK = 8


class TestOpenVLAServer:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.faults = Faults(args)

    def check(self, payload: dict[str, Any]) -> None:
        def image(key: str) -> None:
            img = payload[key]
            require(isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.shape == (224, 224, 3), f"{key}: {describe(img)}")

        if self.args.oft:
            image("full_image")
            image("wrist_image")
            state = payload["state"]
            require(isinstance(state, np.ndarray) and state.shape == (8,), f"state: {describe(state)}")
        else:
            image("image")
            require(isinstance(payload.get("unnorm_key"), str), "unnorm_key must be a string")
        require(isinstance(payload["instruction"], str) and payload["instruction"], "instruction must be a non-empty string")

    def act(self, payload: dict[str, Any], mode: str) -> np.ndarray | list[np.ndarray]:
        self.check(payload)
        if mode == "fail":
            raise RuntimeError("injected policy failure")
        n = self.faults.count
        action = np.array([0.001 * n, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8])
        if mode == "nan":
            action[2] = np.nan
        if self.args.oft:
            return [action.copy() for _ in range(OFT_CHUNK)]
        return action

    # The route, as deploy.py's `predict_action`: a dict body, JSONResponse(action) or "error".
    def predict_action(self, payload: Dict[str, Any]) -> Any:  # noqa: UP006
        mode = self.faults.next()
        log_request(self.args.log, {k: describe(v) for k, v in payload.items()})
        try:
            if mode == "hang":
                time.sleep(self.args.hang_seconds)
            return JSONResponse(self.act(payload, mode))
        except Exception:
            logging.error(traceback.format_exc())
            return "error"


def describe(v: Any) -> Any:
    return describe_array(v) if isinstance(v, np.ndarray) else v


def main() -> None:
    p = fault_args(__doc__ or "")
    p.add_argument("--oft", action="store_true", help="take and answer what OpenVLA-OFT's deploy.py does")
    args = p.parse_args()
    server = TestOpenVLAServer(args)
    app = FastAPI()
    app.post("/act")(server.predict_action)
    # Served as deploy.py serves (uvicorn.run on a host and port: uvicorn then sets TCP_NODELAY on
    # its connections; on a socket handed in it did not here, and every reply waited out the
    # client's delayed ACK, ~40 ms). Port 0: a free port is picked first.
    port = args.port
    if port == 0:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
    announce(port)
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning")

if __name__ == "__main__":
    main_guard(main)
