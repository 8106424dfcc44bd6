"""A policy server that speaks StarVLA's protocol (deployment/model_server/tools/
websocket_policy_server.py): the openpi framing and msgpack-numpy codec, requests routed by "type"
(ping | infer, infer by default), replies {"status", "ok", "type", "request_id", "data" | "error"}.

Its policy checks the batch StarVLA's LIBERO client sends ({"examples": [{"image": [agentview,
wrist], "lang": str}], "do_sample", "use_ddim", "num_ddim_steps"}) and answers
data.normalized_actions [B, T, 7] in [-1, 1], gripper open in [0, 1], like StarVLA's framework.
"""

from __future__ import annotations

import asyncio

import numpy as np
import websockets.asyncio.server
from openpi_client import msgpack_numpy

from common import Faults, announce, describe_array, fault_args, log_request, main_guard, require, send_traceback_and_close

CHUNK = 8


def predict_action(msg: dict, mode: str) -> dict:
    examples = msg["examples"]
    require(isinstance(examples, list) and examples, "examples must be a non-empty list")
    for ex in examples:
        require(len(ex["image"]) == 2, f"expected two views, got {len(ex['image'])}")
        for img in ex["image"]:
            require(img.dtype == np.uint8 and img.shape == (224, 224, 3), f"image {img.dtype} {img.shape}")
        require(isinstance(ex["lang"], str) and ex["lang"], "lang must be a non-empty string")
    require(msg.get("use_ddim") is True and msg.get("num_ddim_steps") == 10, "inference settings missing")
    if mode == "fail":
        raise RuntimeError("injected policy failure")
    b = len(examples)
    normalized = np.zeros((b, CHUNK, 7), dtype=np.float32)
    normalized[:, :, 0] = 0.5  # -> 75% of the x range after min_max un-normalization
    normalized[:, :, 6] = 0.9  # open
    if mode == "nan":
        normalized[0, 2, 1] = np.nan
    if mode == "bad_shape":
        normalized = normalized[:, :, :4]
    return {"normalized_actions": normalized}


async def main(args) -> None:
    faults = Faults(args)

    def route(msg: dict) -> dict:
        req_id = msg.get("request_id", "default")
        mtype = msg.get("type", "infer")
        if mtype == "ping":
            return {"status": "ok", "ok": True, "type": "ping", "request_id": req_id}
        if mtype not in ("infer", "predict_action"):
            return {"status": "error", "ok": False, "type": "unknown", "request_id": req_id, "error": {"message": f"Unsupported message type '{mtype}'"}}
        mode = faults.next()
        log_request(args.log, {"batch": len(msg.get("examples", [])), "keys": sorted(msg), "image": describe_array(msg["examples"][0]["image"][0]), "lang": msg["examples"][0]["lang"]})
        try:
            data = predict_action(msg, mode)
        except Exception as e:
            return {"status": "error", "ok": False, "type": "inference_result", "request_id": req_id, "error": {"message": str(e)}}
        return {"status": "ok", "ok": True, "type": "inference_result", "request_id": req_id, "data": data}

    async def handler(ws):
        packer = msgpack_numpy.Packer()
        await ws.send(packer.pack({"server": "fomo-eval StarVLA test server"}))
        while True:
            try:
                msg = msgpack_numpy.unpackb(await ws.recv())
                if faults.args.hang_on and faults.count + 1 == faults.args.hang_on:
                    await asyncio.sleep(args.hang_seconds)
                await ws.send(packer.pack(route(msg)))
            except websockets.ConnectionClosed:
                break
            except Exception:
                await send_traceback_and_close(ws)
                raise

    async with websockets.asyncio.server.serve(handler, "127.0.0.1", args.port, compression=None, max_size=None) as server:
        announce(server.sockets[0].getsockname()[1])
        await server.serve_forever()


if __name__ == "__main__":
    main_guard(lambda: asyncio.run(main(fault_args(__doc__).parse_args())))
