"""Cost of choosing a light, alone: each light sampler's `sample` on the device at shading
points, against the number of lights, without the ray tracing a render adds (in a render the
lights are geometry too, so every estimator's time per sample grows with N through the BVH).

    python benchmarks/sampler_cost.py [--lights 10,100,...,1000000] [--samples 2^20]
                                      [--points 16]

Prints ns per choice (median of 3) and each sampler's cost relative to its cost at the
smallest N. With few shading points (the default 16, 65,536 choices each) the tree's nodes
near each point's paths stay in the caches; many points (--points 4096, 256 choices each)
spread the descents over the tree as a render's shading points do, so that a tree larger
than the caches is read from memory.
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

from manylights.renderer.device import get_context  # noqa: E402
from manylights.scene.model import LIGHT_PARALLELOGRAM, Lights, Scene, Sensor  # noqa: E402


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
    ap.add_argument("--points", type=int, default=16, help="shading points on the floor")
    args = ap.parse_args(argv)
    ctx, _, info = get_context()
    rng = np.random.default_rng(0)
    P = args.points
    pts = np.column_stack([rng.uniform(-3, 3, P), np.zeros(P), rng.uniform(-3, 3, P),
                           np.zeros(P), np.ones(P), np.zeros(P), np.full((P, 3), 0.7)])
    per_point = max(256, args.samples // P // 256 * 256)
    base = {}
    print(f"{info}; {P * per_point} choices at {P} floor points")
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
            ns = 1e9 * statistics.median(times) / (P * per_point)
            base.setdefault(name, ns)
            cells.append(f"{ns:8.1f} ({ns / base[name]:4.2f}x)")
        print(f"{n:>8} " + " ".join(f"{c:>16}" for c in cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
