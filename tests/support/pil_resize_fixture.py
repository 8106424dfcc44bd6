"""Writes tests/fixtures/pil_resize.json: Pillow's resize of one small image with each filter, the
reference for harness/core/src/image.rs (StarVLA's and openpi's clients resize with PIL).

Usage: .venv/bin/python tests/support/pil_resize_fixture.py
"""

import json
import os

import numpy as np
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
FILTERS = {"nearest": Image.NEAREST, "bilinear": Image.BILINEAR, "bicubic": Image.BICUBIC, "lanczos": Image.LANCZOS}
SIZES = [(24, 17), (50, 45), (32, 12)]  # (height, width): shrink, grow, mixed


def main() -> None:
    rng = np.random.default_rng(1)
    h, w = 32, 40
    yy, xx = np.mgrid[0:h, 0:w]
    # Smooth structure plus noise, so both edges and ramps are exercised.
    base = np.stack([(xx * 6) % 256, (yy * 8) % 256, ((xx + yy) * 3) % 256], axis=-1).astype(np.int32)
    img = np.clip(base + rng.integers(-40, 40, size=base.shape), 0, 255).astype(np.uint8)
    cases = []
    for name, f in FILTERS.items():
        for oh, ow in SIZES:
            out = np.asarray(Image.fromarray(img).resize((ow, oh), f))
            cases.append({"filter": name, "height": oh, "width": ow, "hex": out.tobytes().hex()})
    doc = {"pillow": Image.__version__, "height": h, "width": w, "hex": img.tobytes().hex(), "cases": cases}
    with open(os.path.join(ROOT, "tests/fixtures/pil_resize.json"), "w") as fh:
        json.dump(doc, fh)


if __name__ == "__main__":
    main()
