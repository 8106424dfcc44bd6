"""A policy server that speaks StarVLA's protocol (deployment/model_server/tools/
websocket_policy_server.py): the openpi framing and msgpack-numpy codec, the metadata frame first,
requests routed by "type" (ping | infer, infer by default; a flat dict is the payload), replies
{"status", "ok", "type", "request_id", "data" | "error"}.

Two server generations:
- current (default), PolicyServerWrapper (deployment/model_server/policy_wrapper.py): the metadata
  announces action_chunk_size, available_unnorm_keys and default_unnorm_key; predict_action(examples,
  unnorm_key=None, **kwargs) picks the statistics by unnorm_key (the default when None, an error when
  there is none and several datasets) and answers un-normalized data.actions [B, T, 7];
- --generation older: no such metadata; answers data.normalized_actions in [-1, 1] for the client
  to un-normalize.

The policy checks the batch StarVLA's LIBERO client sends ({"examples": [{"image": [agentview,
wrist], "lang": str}], "unnorm_key", "do_sample", "use_ddim", "num_ddim_steps"}).
"""

from __future__ import annotations

import asyncio

import numpy as np
import websockets.asyncio.server
from openpi_client import msgpack_numpy

from common import Faults, announce, describe_array, fault_args, log_request, main_guard, require, send_traceback_and_close


def metadata(args) -> dict:
    if args.generation == "older":
        return {"server": "fomo-eval StarVLA test server (older)"}
    keys = args.unnorm_keys.split(",")
    default = args.default_unnorm_key or (keys[0] if len(keys) == 1 else None)
    return {"env": "starvla_policy_server", "server": "fomo-eval StarVLA test server", "action_chunk_size": args.chunk,
            "available_unnorm_keys": keys, "default_unnorm_key": default}


def predict_action(msg: dict, mode: str, args, meta: dict) -> dict:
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
    chunk = args.chunk
    if args.generation == "older":
        normalized = np.zeros((b, chunk, 7), dtype=np.float32)
        normalized[:, :, 0] = 0.5  # -> 75% of the x range after min_max un-normalization
        normalized[:, :, 6] = 0.9  # open
        if mode == "nan":
            normalized[0, 2, 1] = np.nan
        if mode == "bad_shape":
            normalized = normalized[:, :, :4]
        return {"normalized_actions": normalized}
    # PolicyServerWrapper.predict_action's choice of statistics.
    key = msg.get("unnorm_key") or meta["default_unnorm_key"]
    if key is None:
        raise ValueError(f"predict_action: unnorm_key not specified and no default set. Pass one of {meta['available_unnorm_keys']}.")
    require(key in meta["available_unnorm_keys"], f"unknown unnorm_key {key!r}")
    actions = np.zeros((b, chunk, 7), dtype=np.float64)
    actions[:, :, 2] = 0.01
    actions[:, :, 6] = 0.9  # open, in the model's [0, 1] convention
    if mode == "nan":
        actions[0, 2, 1] = np.nan
    return {"actions": actions}


async def main(args) -> None:
    faults = Faults(args)
    meta = metadata(args)

    def route(msg: dict) -> dict:
        req_id = msg.get("request_id", "default")
        mtype = msg.get("type", "infer")
        payload = msg.get("payload", msg)
        if mtype == "ping":
            return {"status": "ok", "ok": True, "type": "ping", "request_id": req_id}
        if mtype not in ("infer", "predict_action"):
            error = {"message": f"Unsupported message type '{mtype}'"}
            return {"status": "error", "ok": False, "type": "unknown", "request_id": req_id, "error": error}
        mode = faults.next()
        first = payload["examples"][0]
        log_request(args.log, {
            "batch": len(payload.get("examples", [])), "keys": sorted(payload), "unnorm_key": payload.get("unnorm_key", "<absent>"),
            "image": describe_array(first["image"][0]), "lang": first["lang"],
        })
        try:
            data = predict_action(payload, mode, args, meta)
        except Exception as e:
            return {"status": "error", "ok": False, "type": "inference_result", "request_id": req_id, "error": {"message": str(e)}}
        return {"status": "ok", "ok": True, "type": "inference_result", "request_id": req_id, "data": data}

    async def handler(ws):
        packer = msgpack_numpy.Packer()
        await ws.send(packer.pack(meta))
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
    parser = fault_args(__doc__)
    parser.add_argument("--generation", choices=["current", "older"], default="current")
    parser.add_argument("--chunk", type=int, default=8, help="action_chunk_size (current) / the chunk length answered")
    parser.add_argument("--unnorm-keys", default="libero_goal_no_noops", help="available_unnorm_keys, comma-separated")
    parser.add_argument("--default-unnorm-key", default="", help="default_unnorm_key (empty: the only key, or none)")
    main_guard(lambda: asyncio.run(main(parser.parse_args())))
