"""Writes tests/fixtures/tf_image.json: TensorFlow's image operations as OpenVLA's LIBERO client
calls them (experiments/robot/libero/libero_utils.py::resize_image and
experiments/robot/openvla_utils.py::crop_and_resize / get_vla_action), the reference for
harness/policy/src/remote/tf_image.rs.

Each stage is recorded on its own (the JPEG round trip, the lanczos3 resize, the center crop) and
as the whole client pipeline, on a small image (the outputs in hex) and on a 256x256 image at the
real sizes (256 -> 224; SHA-256 of the outputs), and the JPEG round trip of a 37x50 image (edges
padded to whole blocks). The inputs are made by `pattern` below, which
the Rust test reproduces.

Usage (TensorFlow is not one of the project's dependencies; any Python with it will do):
    python3 -m venv /tmp/tf && /tmp/tf/bin/pip install tensorflow-cpu==2.21.0
    /tmp/tf/bin/python tests/support/tf_image_fixture.py
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import tensorflow as tf

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def pattern(h: int, w: int) -> np.ndarray:
    """Ramps, hard edges and pseudo-random texture, in integer arithmetic the Rust test repeats."""
    y, x, c = np.meshgrid(np.arange(h), np.arange(w), np.arange(3), indexing="ij")
    noise = (x * 7919 + y * 104729 + c * 1299709) * 2654435761 % 4294967296 >> 24
    ramp = (x * 3 + y * 2 + c * 60) % 256
    edge = np.where((x // 9 + y // 13) % 2 == 0, 40, 0)
    return ((ramp + edge + noise // 4) % 256).astype(np.uint8)


def jpeg_round_trip(img: np.ndarray) -> np.ndarray:
    encoded = tf.image.encode_jpeg(img)  # as resize_image: the RLDS builder's JPEG
    return tf.io.decode_image(encoded, expand_animations=False, dtype=tf.uint8).numpy()


def jpeg_variant(img: np.ndarray, chroma_downsampling: bool, dct_method: str) -> np.ndarray:
    """The codec's other settings, which the Rust JPEG pipeline also offers."""
    encoded = tf.image.encode_jpeg(img, quality=80, chroma_downsampling=chroma_downsampling)
    return tf.io.decode_jpeg(encoded, dct_method=dct_method).numpy()


def lanczos3(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    out = tf.image.resize(img, size, method="lanczos3", antialias=True)
    return tf.cast(tf.clip_by_value(tf.round(out), 0, 255), tf.uint8).numpy()


def center_crop(img: np.ndarray, crop_scale: float = 0.9) -> np.ndarray:
    image = tf.image.convert_image_dtype(tf.convert_to_tensor(img), tf.float32)[None]
    side = tf.reshape(tf.clip_by_value(tf.sqrt(crop_scale), 0, 1), shape=(1,))
    offset = (1 - side) / 2
    boxes = tf.stack([offset, offset, offset + side, offset + side], axis=1)
    image = tf.image.crop_and_resize(image, boxes, tf.range(1), img.shape[:2])[0]
    image = tf.clip_by_value(image, 0, 1)
    return tf.image.convert_image_dtype(image, tf.uint8, saturate=True).numpy()


def client(img: np.ndarray, size: int) -> np.ndarray:
    return center_crop(lanczos3(jpeg_round_trip(img), (size, size)))


def main() -> None:
    small = pattern(64, 48)
    cases = {
        "jpeg": jpeg_round_trip(small),
        "jpeg_q80_444_islow": jpeg_variant(small, False, "INTEGER_ACCURATE"),
        "jpeg_q80_420_islow": jpeg_variant(small, True, "INTEGER_ACCURATE"),
        "lanczos3_56x42": lanczos3(small, (56, 42)),
        "lanczos3_40x60": lanczos3(small, (40, 60)),
        "center_crop": center_crop(small),
        "client_56": client(small, 56),
    }
    odd = pattern(37, 50)  # sizes that are not whole JPEG blocks: the edges are padded
    odd_cases = {"jpeg": jpeg_round_trip(odd)}
    full = pattern(256, 256)
    full_cases = {
        "jpeg": jpeg_round_trip(full),
        "lanczos3_224": lanczos3(full, (224, 224)),
        "client_224": client(full, 224),
    }
    doc = {
        "tensorflow": tf.__version__,
        "small": {"height": 64, "width": 48, "cases": {k: {"shape": list(v.shape), "hex": v.tobytes().hex()} for k, v in cases.items()}},
        "odd": {"height": 37, "width": 50, "cases": {k: {"shape": list(v.shape), "hex": v.tobytes().hex()} for k, v in odd_cases.items()}},
        "full": {
            "height": 256,
            "width": 256,
            "cases": {k: {"shape": list(v.shape), "sha256": hashlib.sha256(v.tobytes()).hexdigest()} for k, v in full_cases.items()},
        },
    }
    with open(os.path.join(ROOT, "tests/fixtures/tf_image.json"), "w") as fh:
        json.dump(doc, fh)


if __name__ == "__main__":
    main()
