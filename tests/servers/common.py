"""Shared pieces of the test policy servers: fault injection and a request log.

The servers follow the public server code of each project (message layout, framing, error
behaviour). Their "policy" checks that the request has the layout that project's own LIBERO client
sends and answers a deterministic chunk, so a client that sends the wrong thing fails the test.
"""

from __future__ import annotations

import argparse
import json
import sys


def fault_args(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--port", type=int, default=0, help="0 picks a free port; the port is printed as 'PORT n'")
    p.add_argument("--log", help="append one JSON line per request: what the client sent")
    p.add_argument("--fail-on", type=int, default=0, help="raise inside the policy on request N (1-based)")
    p.add_argument("--nan-on", type=int, default=0, help="answer NaN actions on request N")
    p.add_argument("--bad-shape-on", type=int, default=0, help="answer a wrongly shaped chunk on request N")
    p.add_argument("--hang-on", type=int, default=0, help="do not answer request N for --hang-seconds")
    p.add_argument("--hang-seconds", type=float, default=30.0)
    p.add_argument("--ping-on", type=int, default=0, help="answer request N only with websocket pings, every 0.5 s for --hang-seconds")
    p.add_argument("--fragment-on", type=int, default=0, help="answer request N in fragments, one every 0.5 s, never the last")
    p.add_argument("--restart-after", type=int, default=0, help="drop every connection and the listener after N replies, then listen again")
    return p


def announce(port: int) -> None:
    print(f"PORT {port}", flush=True)


class Faults:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.count = 0

    def next(self) -> str:
        """Counts a request and says what to do with it: ok | fail | nan | bad_shape | hang | ping | fragment."""
        self.count += 1
        a = self.args
        websocket = (("ping", getattr(a, "ping_on", 0)), ("fragment", getattr(a, "fragment_on", 0)))
        for name, n in (("fail", a.fail_on), ("nan", a.nan_on), ("bad_shape", a.bad_shape_on), ("hang", a.hang_on), *websocket):
            if n and self.count == n:
                return name
        return "ok"

    def restart_due(self) -> bool:
        return bool(self.args.restart_after) and self.count == self.args.restart_after


def log_request(path: str | None, entry: dict) -> None:
    if path:
        with open(path, "a") as f:
            f.write(json.dumps(entry) + "\n")


def require(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


def describe_array(a) -> dict:
    return {"dtype": str(a.dtype), "shape": list(a.shape)}


async def send_traceback_and_close(ws) -> None:
    """openpi's (and StarVLA's) server behaviour on an exception: the traceback as a text frame,
    then close code 1011."""
    import traceback

    import websockets.frames

    await ws.send(traceback.format_exc())
    await ws.close(code=websockets.frames.CloseCode.INTERNAL_ERROR, reason="Internal server error. Traceback included in previous frame.")


def main_guard(fn) -> None:
    try:
        fn()
    except KeyboardInterrupt:
        sys.exit(0)
