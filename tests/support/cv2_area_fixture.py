"""Writes tests/fixtures/cv2_area.json: OpenCV's INTER_AREA shrink of one image to a few sizes, the
reference for the `area` resize in harness/core/src/image.rs (StarVLA's LIBERO client resizes with it).

Usage: .venv/bin/python tests/support/cv2_area_fixture.py
"""

import json
import os

import cv2
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main() -> None:
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, size=(64, 64, 3), dtype=np.uint8)
    img[16:40, 8:30] = (200, 30, 90)  # a flat patch next to noise
    cases = []
    for h, w in [(56, 56), (32, 32), (45, 37), (20, 63)]:
        out = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        cases.append({"height": h, "width": w, "hex": out.tobytes().hex()})
    doc = {"opencv": cv2.__version__, "height": 64, "width": 64, "hex": img.tobytes().hex(), "cases": cases}
    with open(os.path.join(ROOT, "tests/fixtures/cv2_area.json"), "w") as fh:
        json.dump(doc, fh)


if __name__ == "__main__":
    main()
