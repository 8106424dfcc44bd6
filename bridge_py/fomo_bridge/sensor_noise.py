"""LIBERO-Plus' sensor-noise corruptions, seeded per frame.

Upstream applies them inside its env wrapper with numpy's global RNG, which the published loop's
`env.seed()` seeds once per instance, so each frame's corruption depends on every draw before it.
We call upstream's own corruption functions (so the
corruption itself is exactly upstream's), with the global RNG seeded for the call with the seed the
orchestrator sends (`corrupt` request: which frames are corrupted and with which seed is decided in
Rust, fomo_core::perturb::sensor) and restored afterwards.

Noise ids (from the instance name's `_noise_N`): 1-10 motion blur, 11-20 gaussian blur,
21-30 zoom blur, 31-40 fog, 41-50 glass blur; severity = (N - 1) % 10 + 1.
"""

from __future__ import annotations

import numpy as np

KINDS = ("motion_blur", "gaussian_blur", "zoom_blur", "fog", "glass_blur")


def describe(noise: int) -> dict[str, object]:
    if not 1 <= noise <= 50:
        raise ValueError(f"LIBERO-Plus noise id must be 1..50, not {noise}")
    return {"kind": KINDS[(noise - 1) // 10], "severity": (noise - 1) % 10 + 1}


def apply(noise: int, image: np.ndarray, seed: int) -> np.ndarray:
    """The corrupted copy of `image` (H x W x 3 uint8, as rendered), numpy seeded `seed` (32 bits)."""
    from PIL import Image

    from liberoplus.liberoplus.envs import env_wrapper as upstream

    spec = describe(noise)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"sensor noise corrupts uint8 [H, W, 3] images, not {image.dtype} {list(image.shape)}")
    if not 0 <= seed < 2**32:
        raise ValueError(f"numpy's seed has 32 bits; {seed} does not fit")
    fn = getattr(upstream, str(spec["kind"]))
    saved = np.random.get_state()
    try:
        np.random.seed(np.uint32(seed))
        out = fn(Image.fromarray(image), severity=int(spec["severity"]))  # type: ignore[arg-type]
    finally:
        np.random.set_state(saved)
    out = np.asarray(out)
    if out.shape != image.shape:
        raise ValueError(f"{spec['kind']} returned shape {out.shape} for an image of shape {image.shape}")
    return np.ascontiguousarray(np.clip(out, 0, 255).astype(np.uint8))
