"""FLIP (Andersson et al. 2020, the `flip-evaluator` package) between tone-mapped images:
the difference a viewer sees flipping between a render and the reference on a display.

Both images go through the display transform of the PNG previews (scaled by 2^exposure,
clipped to [0, 1], sRGB-encoded) and are compared as LDR images at FLIP's default 67
pixels per degree. The map is per pixel in [0, 1]; its mean is the mean FLIP."""

from __future__ import annotations

import numpy as np

PIXELS_PER_DEGREE = 67.0


def tone_map(rgb, exposure: float = 0.0) -> np.ndarray:
    """Linear RGB -> display values in [0, 1] (float32), as the PNG previews show them."""
    from manylights.renderer.output import srgb_encode
    x = np.clip(np.asarray(rgb, np.float64) * (2.0 ** exposure), 0.0, 1.0)
    return srgb_encode(x).astype(np.float32)


def flip_map(image, ref, exposure: float = 0.0) -> tuple[np.ndarray, float]:
    """The FLIP error map (H, W) float64 and its mean, of `image` against `ref`."""
    import flip_evaluator
    a = np.ascontiguousarray(tone_map(ref, exposure))
    b = np.ascontiguousarray(tone_map(image, exposure))
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"flip_map takes two (H, W, 3) images (got {a.shape}, {b.shape})")
    m, mean, _ = flip_evaluator.evaluate(a, b, "LDR", inputsRGB=True, applyMagma=False,
                                         parameters={"ppd": PIXELS_PER_DEGREE})
    m = np.asarray(m, np.float64).reshape(a.shape[:2])
    if not np.isfinite(m).all():
        raise AssertionError("FLIP returned non-finite values (a bug)")
    return m, float(mean)
