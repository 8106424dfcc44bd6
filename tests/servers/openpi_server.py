"""A policy server that speaks openpi's protocol (openpi.serving.websocket_policy_server) with the
real `openpi-client` codec: metadata frame first, msgpack observations in, {"actions": [H, D]} out;
on an exception a text frame with the traceback, then close code 1011.

Its policy checks the LIBERO element openpi's examples/libero/main.py sends. With --tls-cert and
--tls-key it serves wss:// (as openpi's hosted servers, which its client reaches with an API key);
with --api-key it refuses (HTTP 401) a handshake without `Authorization: Api-Key KEY`.
"""

from __future__ import annotations

import asyncio
import http
import ssl
import time

import numpy as np
import websockets.asyncio.server
from openpi_client import msgpack_numpy

from common import Faults, announce, describe_array, fault_args, log_request, main_guard, require, send_traceback_and_close

HORIZON = 10


def policy(obs: dict, mode: str) -> dict:
    for key in ("observation/image", "observation/wrist_image"):
        img = obs[key]
        require(img.dtype == np.uint8 and img.shape == (224, 224, 3), f"{key}: {img.dtype} {img.shape}")
    state = obs["observation/state"]
    require(state.shape == (8,), f"observation/state shape {state.shape}")
    require(isinstance(obs["prompt"], str) and obs["prompt"], "prompt must be a non-empty string")
    if mode == "fail":
        raise RuntimeError("injected policy failure")
    actions = np.zeros((HORIZON, 7))
    actions[:, 6] = -1.0  # env convention: open
    actions[:, 0] = 0.01 * np.arange(HORIZON)
    if mode == "nan":
        actions[3, 2] = np.nan
    if mode == "bad_shape":
        actions = np.zeros((HORIZON, 5))
    return {"actions": actions}


async def stall(ws, mode: str, seconds: float) -> None:
    """Keeps the connection busy without ever answering: pings (each answered by the client's pong)
    or the fragments of a reply whose final fragment comes only after `seconds`."""
    if mode == "ping":
        for _ in range(int(seconds / 0.5)):
            await ws.ping()
            await asyncio.sleep(0.5)
        return

    async def fragments():
        for _ in range(int(seconds / 0.5)):
            yield b"\x00" * 16
            await asyncio.sleep(0.5)
        await asyncio.sleep(seconds)  # the final fragment only after the whole stall

    await ws.send(fragments())


async def main(args) -> None:
    faults = Faults(args)
    stop_serving = asyncio.Event()

    async def handler(ws):
        packer = msgpack_numpy.Packer()
        await ws.send(packer.pack({"server": "fomo-eval openpi test server", "action_horizon": HORIZON}))
        while True:
            try:
                obs = msgpack_numpy.unpackb(await ws.recv())
                mode = faults.next()
                log_request(args.log, {k: describe_array(v) if isinstance(v, np.ndarray) else v for k, v in obs.items()})
                if mode == "hang":
                    await asyncio.sleep(args.hang_seconds)
                if mode in ("ping", "fragment"):
                    await stall(ws, mode, args.hang_seconds)
                    break
                start = time.monotonic()
                action = policy(obs, mode)
                action["server_timing"] = {"infer_ms": 1000 * (time.monotonic() - start)}
                await ws.send(packer.pack(action))
                if faults.restart_due():
                    stop_serving.set()
            except websockets.ConnectionClosed:
                break
            except Exception:
                await send_traceback_and_close(ws)
                raise

    tls = None
    if args.tls_cert:
        tls = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        tls.load_cert_chain(args.tls_cert, args.tls_key)

    def check_key(connection, request):
        if args.api_key and request.headers.get("Authorization") != f"Api-Key {args.api_key}":
            return connection.respond(http.HTTPStatus.UNAUTHORIZED, "a valid API key is required\n")
        return None

    port = args.port
    while True:
        async with websockets.asyncio.server.serve(handler, "127.0.0.1", port, compression=None, max_size=None, ssl=tls,
                                                   process_request=check_key) as server:
            port = server.sockets[0].getsockname()[1]
            announce(port)
            await stop_serving.wait()
        # "Restart": every connection and the listener are gone for a moment, then back on the same port.
        stop_serving.clear()
        args.restart_after = 0
        await asyncio.sleep(1.0)


if __name__ == "__main__":
    parser = fault_args(__doc__)
    parser.add_argument("--tls-cert", help="serve wss:// with this PEM certificate (and --tls-key)")
    parser.add_argument("--tls-key")
    parser.add_argument("--api-key", help="require this key in the handshake's Authorization header")
    main_guard(lambda: asyncio.run(main(parser.parse_args())))
