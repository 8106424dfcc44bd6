"""Serves a Python policy callable to the fomo-eval binary on 127.0.0.1.

The wire is the REST protocol the binary already speaks to OpenVLA's `vla-scripts/deploy.py`
(`--policy openvla+http://HOST:PORT`): `POST /act`, a JSON body whose arrays are json_numpy objects
(`{"__numpy__": base64, "dtype", "shape"}`), the action chunk back as one such object, or the JSON
string "error" when the policy raised (that episode fails; the run goes on). It needs nothing but
the standard library and numpy, which is why it is the one used here (docs/python.md).

Each fomo-eval worker holds one keep-alive connection and sends one observation at a time; requests
that arrive together (one per worker) are handed to the callable as one batch.
"""

from __future__ import annotations

import base64
import http.server
import json
import queue
import sys
import threading
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# The batch the callable receives: {"images": {camera: uint8 [B, H, W, 3]}, "state": float64 [B, S],
# "instruction": [B strings]}. It returns actions [B, D] or [B, T, D] (or a list of B arrays).
Batch = dict[str, Any]
PolicyFn = Callable[[Batch], Any]


def encode_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    return {"__numpy__": base64.b64encode(a.tobytes()).decode("ascii"), "dtype": a.dtype.str, "shape": list(a.shape)}


def _decode(obj: dict[str, Any]) -> Any:
    if "__numpy__" in obj:
        data = base64.b64decode(obj["__numpy__"])
        return np.frombuffer(data, dtype=np.dtype(obj["dtype"])).reshape(obj["shape"])
    return obj


def decode_body(body: bytes) -> dict[str, Any]:
    return json.loads(body, object_hook=_decode)


@dataclass
class _Request:
    observation: dict[str, Any]
    done: threading.Event = field(default_factory=threading.Event)
    reply: bytes = b""


class PolicyServer:
    """The callable behind an HTTP server on 127.0.0.1 (a free port unless one is given).

    `cameras`: the body keys of the images (the order they are stacked in the batch's dict);
    `state_key`, `prompt_key`: the other body keys. Policy errors are kept in `errors` (one
    traceback each) and printed to stderr."""

    def __init__(self, policy: PolicyFn, cameras: list[str], state_key: str = "state", prompt_key: str = "instruction",
                 max_batch: int = 64, gather_s: float = 0.005, port: int = 0) -> None:
        self.policy, self.cameras, self.state_key, self.prompt_key = policy, cameras, state_key, prompt_key
        self.max_batch, self.gather_s = max_batch, gather_s
        self.errors: list[str] = []
        self.calls = 0
        self._pending: queue.Queue[_Request | None] = queue.Queue()
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def do_POST(self) -> None:  # noqa: N802 (the stdlib's name)
                length = int(self.headers.get("Content-Length", "0"))
                body = self.rfile.read(length)
                try:
                    req = _Request(decode_body(body))
                except (ValueError, KeyError, TypeError) as exc:
                    server._record_error(f"unreadable request: {exc}")
                    self._answer(b'"error"')
                    return
                server._pending.put(req)
                req.done.wait()
                self._answer(req.reply)

            def _answer(self, payload: bytes) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the stdlib's name)
                pass

        self._http = http.server.ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self._http.daemon_threads = True
        self.port = self._http.server_address[1]
        self._threads = [threading.Thread(target=self._http.serve_forever, daemon=True),
                         threading.Thread(target=self._batcher, daemon=True)]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> PolicyServer:
        for t in self._threads:
            t.start()
        return self

    def close(self) -> None:
        self._http.shutdown()
        self._http.server_close()
        self._pending.put(None)

    def _record_error(self, text: str) -> None:
        self.errors.append(text)
        print(f"fomo_eval: the policy failed: {text}", file=sys.stderr)

    def _gather(self) -> list[_Request] | None:
        first = self._pending.get()
        if first is None:
            return None
        batch = [first]
        while len(batch) < self.max_batch:
            try:
                nxt = self._pending.get(timeout=self.gather_s)
            except queue.Empty:
                break
            if nxt is None:
                self._pending.put(None)
                break
            batch.append(nxt)
        return batch

    def _batcher(self) -> None:
        while (batch := self._gather()) is not None:
            try:
                replies = self._act([r.observation for r in batch])
            except Exception:  # noqa: BLE001 (any error of the user's callable fails its episodes)
                self._record_error(traceback.format_exc())
                replies = [b'"error"'] * len(batch)
            for req, reply in zip(batch, replies, strict=True):
                req.reply = reply
                req.done.set()

    def _act(self, observations: list[dict[str, Any]]) -> list[bytes]:
        batch: Batch = {
            "images": {c: np.stack([o[c] for o in observations]) for c in self.cameras},
            "instruction": [str(o[self.prompt_key]) for o in observations],
        }
        if all(self.state_key in o for o in observations):
            batch["state"] = np.stack([o[self.state_key] for o in observations])
        self.calls += 1
        out = self.policy(batch)
        actions = [np.asarray(a, dtype=np.float64) for a in out]
        if len(actions) != len(observations):
            raise ValueError(f"the policy returned {len(actions)} action chunks for a batch of {len(observations)}")
        return [json.dumps(encode_array(a)).encode() for a in actions]
