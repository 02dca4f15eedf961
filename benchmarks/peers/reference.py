"""The shared reference image of a scene: one renderer at high spp, in two independent
halves, so that its own error is known.

The reference is (A + B) / 2 of two halves rendered with seeds of their own; its per-pixel
variance of the mean is (A - B)^2 / 4, and that over (ref^2 + eps), averaged, is its
expected relMSE: what every relMSE measured against it carries on top of the measured
renderer's own. Halves grow a chunk at a time, turn about, until that expected relMSE is
at most `target` or the time budget is spent. Kept in a cache folder under a key of the
scene text, the renderer's label and its version, and reused while it is good enough.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import numpy as np

from manylights.analysis.metrics import expected_relmse

REFERENCE_SEED = 1_000_003   # far from the sweeps' seeds


def reference(render_one, label: str, version: str, scene_path: Path, target: float,
              budget_s: float, cache: Path, chunk: int = 256, log=print) -> dict:
    """render_one(spp, seed) -> image (H, W, 3) float64. Returns mean, variance, spp,
    seconds (wall, all calls), expected_relmse, renderer, cached."""
    key = hashlib.blake2b((scene_path.read_text() + label + version).encode(),
                          digest_size=8).hexdigest()
    path = cache / f"reference-{scene_path.stem}-{label}-{key}.npz"
    if path.exists():
        z = np.load(path)
        err = expected_relmse(z["variance"], z["mean"])
        if err <= target:
            return {"mean": z["mean"], "variance": z["variance"], "spp": int(z["spp"]),
                    "seconds": float(z["seconds"]), "expected_relmse": err,
                    "renderer": label, "cached": True}
    sums = [None, None]
    done, calls = 0, 0
    t0 = time.perf_counter()
    while True:
        for half in range(2):
            img = render_one(chunk, REFERENCE_SEED + 7919 * calls)
            calls += 1
            sums[half] = img * chunk if sums[half] is None else sums[half] + img * chunk
        done += chunk
        a, b = sums[0] / done, sums[1] / done
        mean, variance = (a + b) / 2, (a - b) ** 2 / 4
        err = expected_relmse(variance, mean)
        seconds = time.perf_counter() - t0
        log(f"    reference {label}: {2 * done} spp, {seconds:.0f} s, expected relMSE {err:.2e}")
        if (err <= target and done >= 2 * chunk) or seconds >= budget_s:
            break
    np.savez(path, mean=mean, variance=variance, spp=2 * done, seconds=seconds)
    return {"mean": mean, "variance": variance, "spp": 2 * done, "seconds": seconds,
            "expected_relmse": err, "renderer": label, "cached": False}
