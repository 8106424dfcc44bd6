"""The worker's framing, against the layout documented in docs/protocol.md."""

import json

import numpy as np
import pytest

from fomo_bridge.wire import Message, decode, encode


def test_round_trip_keeps_dtype_shape_and_bytes():
    img = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    act = np.linspace(-1, 1, 14).reshape(2, 7)
    frames = encode(Message({"type": "observation", "id": 4}, {"agentview": img, "actions": act}))
    header = json.loads(frames[0])
    assert header["blobs"] == [
        {"name": "agentview", "dtype": "uint8", "shape": [2, 3, 3]},
        {"name": "actions", "dtype": "float64", "shape": [2, 7]},
    ]
    assert frames[1] == img.tobytes()  # raw bytes, no base64, no JSON arrays
    back = decode(frames)
    assert back.header == {"type": "observation", "id": 4}
    np.testing.assert_array_equal(back.blobs["agentview"], img)
    np.testing.assert_array_equal(back.blobs["actions"], act)


def test_frame_count_and_size_are_checked():
    frames = encode(Message({"type": "x"}, {"a": np.zeros(3)}))
    with pytest.raises(ValueError, match="describes 1 blobs but 0 frames"):
        decode(frames[:1])
    with pytest.raises(ValueError, match="elements for shape"):
        decode([frames[0], frames[1][:8]])


def test_unsupported_dtype_is_refused():
    with pytest.raises(ValueError, match="unsupported dtype"):
        encode(Message({"type": "x"}, {"a": np.zeros(3, dtype=np.int64)}))


def test_render_failures_name_the_debian_packages(monkeypatch):
    from fomo_bridge.libero_env import explain_render_failure

    monkeypatch.setenv("MUJOCO_GL", "egl")
    err = explain_render_failure(RuntimeError("Failed to initialize OpenGL (EGL_NOT_INITIALIZED)"))
    assert "apt-get install libegl1" in str(err) and "--render-backend osmesa" in str(err)
    other = ValueError("unrelated")
    assert explain_render_failure(other) is other
