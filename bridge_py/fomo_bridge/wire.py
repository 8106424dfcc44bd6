"""Framing of protocol messages: frame 0 is a UTF-8 JSON header, frames 1.. are raw blobs.

Every blob is described in order by header["blobs"] as {"name", "dtype", "shape"}; blobs are
C-contiguous little-endian arrays, never base64 or JSON lists.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

_ALLOWED_DTYPES = {"uint8", "float32", "float64"}


@dataclass
class Message:
    header: dict[str, Any]
    blobs: dict[str, np.ndarray] = field(default_factory=dict)


def encode(msg: Message) -> list[bytes]:
    descriptors = []
    frames: list[bytes] = []
    for name, arr in msg.blobs.items():
        arr = np.ascontiguousarray(arr)
        dtype = arr.dtype.newbyteorder("<").name if arr.dtype.byteorder == ">" else arr.dtype.name
        if dtype not in _ALLOWED_DTYPES:
            raise ValueError(f"blob {name!r} has unsupported dtype {dtype}")
        descriptors.append({"name": name, "dtype": dtype, "shape": list(arr.shape)})
        frames.append(arr.astype(arr.dtype.newbyteorder("<"), copy=False).tobytes())
    header = dict(msg.header)
    header["blobs"] = descriptors
    return [json.dumps(header, separators=(",", ":")).encode("utf-8"), *frames]


def decode(frames: list[bytes]) -> Message:
    if not frames:
        raise ValueError("empty message")
    header = json.loads(frames[0].decode("utf-8"))
    if not isinstance(header, dict):
        raise ValueError("header is not a JSON object")
    descriptors = header.pop("blobs", [])
    if len(descriptors) != len(frames) - 1:
        raise ValueError(f"header describes {len(descriptors)} blobs but {len(frames) - 1} frames follow")
    blobs: dict[str, np.ndarray] = {}
    for desc, raw in zip(descriptors, frames[1:], strict=True):
        dtype = desc["dtype"]
        if dtype not in _ALLOWED_DTYPES:
            raise ValueError(f"blob {desc['name']!r} has unsupported dtype {dtype}")
        shape = tuple(int(d) for d in desc["shape"])
        arr = np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<"))
        if arr.size != int(np.prod(shape)):
            raise ValueError(f"blob {desc['name']!r}: {arr.size} elements for shape {shape}")
        blobs[desc["name"]] = arr.reshape(shape)
    return Message(header, blobs)
