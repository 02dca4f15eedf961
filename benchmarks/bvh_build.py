"""Time the host BVH builder (manylights.accel.bvh.build_bvh) on random soups and a grid mesh.

    python benchmarks/bvh_build.py [--sizes 10000 100000 1000000] [--repeat 3]

Prints, per scene: build seconds (best of --repeat; one run for scenes of 1M triangles or
more), node and leaf counts, mean leaf size, SAH cost (traversal 1, triangle 1, relative to the
root's area) and depth. The peak resident memory of the whole process comes last.
"""

import argparse
import platform
import resource
import time

import numpy as np

from manylights.accel.bvh import build_bvh


def uniform_soup(rng, n):
    """n random triangles in the unit cube, their size half the mean spacing of their centres
    (so the overlap does not change with n)."""
    size = 0.5 * n ** (-1 / 3)
    return (rng.random((n, 1, 3)) + size * rng.standard_normal((n, 3, 3))).astype(np.float32)


def grid_mesh(n):
    """A k x k-quad heightfield with about n triangles (2 k^2)."""
    k = max(1, int(round((n / 2) ** 0.5)))
    x, y = np.meshgrid(np.linspace(0, 1, k + 1), np.linspace(0, 1, k + 1), indexing='ij')
    z = 0.1 * np.sin(8 * x) * np.cos(6 * y)
    p = np.stack([x, y, z], axis=-1)
    a, b, c, d = p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]
    tri = np.concatenate([np.stack([a, b, c], -2), np.stack([a, c, d], -2)])
    return tri.reshape(-1, 3, 3).astype(np.float32)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--sizes', type=int, nargs='+', default=[10_000, 100_000, 1_000_000])
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--bins', type=int, default=16)
    ap.add_argument('--max-leaf-size', type=int, default=4)
    args = ap.parse_args()

    print(f"numpy {np.__version__}, python {platform.python_version()}, {platform.machine()}")
    print(f"{'scene':<14}{'tris':>9}{'seconds':>9}{'Mtri/s':>8}{'nodes':>10}{'leaves':>9}"
          f"{'tri/leaf':>9}{'SAH':>9}{'depth':>6}")
    rng = np.random.default_rng(0)
    for n in args.sizes:
        for name, tri in (('uniform soup', uniform_soup(rng, n)), ('grid mesh', grid_mesh(n))):
            best = np.inf
            for _ in range(1 if tri.shape[0] >= 1_000_000 else args.repeat):
                t0 = time.perf_counter()
                bvh = build_bvh(tri, max_leaf_size=args.max_leaf_size, bins=args.bins)
                best = min(best, time.perf_counter() - t0)
            leaves = int((bvh.nodes['count'] > 0).sum())
            print(f"{name:<14}{tri.shape[0]:>9}{best:>9.3f}{tri.shape[0] / best / 1e6:>8.2f}"
                  f"{bvh.num_nodes:>10}{leaves:>9}{tri.shape[0] / leaves:>9.2f}"
                  f"{bvh.sah_cost:>9.1f}{bvh.depth:>6}", flush=True)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of the process: {rss:.0f} MiB")


if __name__ == '__main__':
    main()
