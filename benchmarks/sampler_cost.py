"""Cost of choosing a light, alone: each light sampler's `sample` on the device at shading
points, against the number of lights, without the ray tracing a render adds (in a render the
lights are geometry too, so every estimator's time per sample grows with N through the BVH).

    python benchmarks/sampler_cost.py [--lights 10,100,...,1000000] [--samples 2^20]

Prints ns per choice (median of 3) and each sampler's cost relative to its cost at the
smallest N.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from samplers import SamplerHarness  # noqa: E402  (the tests' harness: the render's program)

from manylights.device import get_context  # noqa: E402
from manylights.scene import LIGHT_PARALLELOGRAM, Lights, Scene, Sensor  # noqa: E402


def lights_over_floor(n, rng):
    c = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(0.6, 2.5, n), rng.uniform(-4, 4, n)])
    s = 0.05
    return Lights(np.full(n, LIGHT_PARALLELOGRAM, np.int32), c - [s / 2, 0, s / 2],
                  np.tile([s, 0.0, 0.0], (n, 1)), np.tile([0.0, 0.0, s], (n, 1)),
                  10 ** rng.uniform(0, 4, (n, 1)) * rng.uniform(0.6, 1, (n, 3)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lights", default="10,100,1000,10000,100000,1000000")
    ap.add_argument("--samples", type=int, default=1 << 20)
    ap.add_argument("--samplers", default="uniform,power,tree")
    args = ap.parse_args(argv)
    ctx, _, info = get_context()
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-3, 3, 16), np.zeros(16), rng.uniform(-3, 3, 16),
                           np.zeros(16), np.ones(16), np.zeros(16), np.full((16, 3), 0.7)])
    per_point = args.samples // 16 // 256 * 256
    base = {}
    print(f"{info}; {16 * per_point} choices at 16 floor points")
    print(f"{'N':>8} " + " ".join(f"{s:>16}" for s in args.samplers.split(",")))
    for n in [int(x) for x in args.lights.split(",")]:
        scene = Scene(path=None, sensor=Sensor(np.eye(4), 40.0, "x", 4, 4, 1),
                      lights=lights_over_floor(n, rng))
        cells = []
        for name in args.samplers.split(","):
            h = SamplerHarness(ctx, scene, name)
            h.sample(pts, 256)  # build and warm up
            times = []
            for _ in range(3):
                t = time.perf_counter()
                h.sample(pts, per_point)
                times.append(time.perf_counter() - t)
            ns = 1e9 * statistics.median(times) / (16 * per_point)
            base.setdefault(name, ns)
            cells.append(f"{ns:8.1f} ({ns / base[name]:4.2f}x)")
        print(f"{n:>8} " + " ".join(f"{c:>16}" for c in cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
