"""A policy server built on vla-eval's own model-server classes (PyPI `vla-eval`, in .venv-vlaeval):
a `PredictModelServer` subclass served by `vla_eval.model_servers.serve.serve_async`, so the
envelope, HELLO, specs, EPISODE_START / OBSERVATION / ACTION / EPISODE_END, ERROR replies, the
server-side chunk buffer and `/health` are exactly vla-eval's.

Its "model" checks each observation has the layout vla-eval's LIBERO benchmark sends (an RGB image
per declared camera, `task_description`, the 8-d `states` when it asked for them) and answers a
deterministic chunk: small moves derived from the image mean and the step, gripper -1. Faults
(--fail-on, --hang-on, --close-on) count `predict` calls; the log has one line per message.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import anyio
import numpy as np
from vla_eval.model_servers.base import SessionContext
from vla_eval.model_servers.predict import PredictModelServer
from vla_eval.model_servers.serve import serve_async
from vla_eval.specs import (
    GRIPPER_CLOSE_NEG,
    GRIPPER_CLOSE_POS,
    IMAGE_RGB,
    LANGUAGE,
    POSITION_DELTA,
    ROTATION_AA,
    ROTATION_EULER,
    STATE_EEF_POS_AA_GRIP,
    DimSpec,
)


def log(path: str | None, entry: dict[str, Any]) -> None:
    if path:
        with open(path, "a") as f:
            f.write(json.dumps(entry) + "\n")


class TestServer(PredictModelServer):
    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(chunk_size=args.chunk_size)
        self.args = args
        self.predicts = 0

    def get_observation_params(self) -> dict[str, Any]:
        return {"send_wrist_image": self.args.wrist, "send_state": self.args.state}

    def get_action_spec(self) -> dict[str, DimSpec]:
        rotation = ROTATION_EULER if self.args.rotation == "euler" else ROTATION_AA
        gripper = GRIPPER_CLOSE_NEG if self.args.gripper == "close_negative" else GRIPPER_CLOSE_POS
        return {"position": POSITION_DELTA, "rotation": rotation, "gripper": gripper}

    def get_observation_spec(self) -> dict[str, DimSpec]:
        spec = {"agentview": IMAGE_RGB, "language": LANGUAGE}
        if self.args.wrist:
            spec["wrist"] = IMAGE_RGB
        if self.args.state:
            spec["state"] = STATE_EEF_POS_AA_GRIP
        return spec

    async def on_episode_start(self, config: dict[str, Any], ctx: SessionContext) -> None:
        log(self.args.log, {"type": "episode_start", "session": ctx.session_id, "payload": config})

    async def on_episode_end(self, result: dict[str, Any], ctx: SessionContext) -> None:
        log(self.args.log, {"type": "episode_end", "session": ctx.session_id, "payload": result})

    async def on_observation(self, obs: dict[str, Any], ctx: SessionContext) -> None:
        images = obs.get("images", {})
        entry = {
            "type": "observation",
            "session": ctx.session_id,
            "step": ctx.step,
            "images": {k: {"dtype": str(v.dtype), "shape": list(v.shape)} for k, v in images.items()},
            "task_description": obs.get("task_description"),
            "states": None if obs.get("states") is None else {"dtype": str(obs["states"].dtype), "shape": list(obs["states"].shape)},
        }
        log(self.args.log, entry)
        await super().on_observation(obs, ctx)

    def predict(self, obs: dict[str, Any], ctx: SessionContext) -> dict[str, Any]:
        self.predicts += 1
        n = self.predicts
        if n == self.args.fail_on:
            raise RuntimeError("injected policy failure")
        if n == self.args.hang_on:
            time.sleep(self.args.hang_seconds)
        if n == self.args.close_on:
            os._exit(17)  # the server dies mid-episode
        images = obs["images"]
        want = ["agentview"] + (["wrist"] if self.args.wrist else [])
        if sorted(images) != sorted(want):
            raise ValueError(f"expected images {want}, got {sorted(images)}")
        for name, img in images.items():
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise ValueError(f"image {name}: {img.dtype} {img.shape}")
        if not isinstance(obs.get("task_description"), str) or not obs["task_description"]:
            raise ValueError("no task_description")
        if self.args.state and np.asarray(obs.get("states")).shape != (8,):
            raise ValueError(f"states: {obs.get('states')!r}")
        mean = float(images["agentview"].mean()) / 255.0
        chunk = np.zeros((self.args.chunk_size, 7), dtype=np.float32)
        for t in range(self.args.chunk_size):
            chunk[t, :3] = 0.1 * np.sin(mean * 10 + t + ctx.step)
            chunk[t, 6] = -1.0 if self.args.gripper != "close_negative" else 1.0
        return {"actions": chunk}


async def main(args: argparse.Namespace) -> None:
    server = TestServer(args)
    async with anyio.create_task_group() as tg:
        port = await tg.start(serve_async, server, "127.0.0.1", args.port)
        print(f"PORT {port}", flush=True)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--port", type=int, default=0, help="0 picks a free port; printed as 'PORT n'")
    p.add_argument("--log", help="append one JSON line per message the server handled")
    p.add_argument("--chunk-size", type=int, default=4, help="the server-side chunk (one action per reply)")
    p.add_argument("--wrist", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--state", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--rotation", choices=["axis_angle", "euler"], default="axis_angle")
    p.add_argument("--gripper", choices=["close_positive", "close_negative"], default="close_positive")
    p.add_argument("--fail-on", type=int, default=0, help="raise inside predict on call N (1-based)")
    p.add_argument("--hang-on", type=int, default=0, help="sleep --hang-seconds inside predict call N")
    p.add_argument("--hang-seconds", type=float, default=30.0)
    p.add_argument("--close-on", type=int, default=0, help="exit the server process inside predict call N")
    try:
        anyio.run(main, p.parse_args())
    except KeyboardInterrupt:
        sys.exit(0)
