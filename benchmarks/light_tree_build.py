"""Time the host light-tree builder (manylights.lights.tree.build_light_tree) on random lights
and on an emissive mesh.

    python benchmarks/light_tree_build.py [--sizes 1000 10000 100000 1000000] [--repeat 3]

Each (scene, size) is built in a fresh subprocess, so that its peak memory is its own. Prints
build seconds (wall, best of --repeat; one run from 1M lights on) and the process CPU seconds
of that run, node count, depth, the tree's device memory (nodes and trails) and the build's
peak resident memory above the process's before it started (lights already made).
"""

import argparse
import json
import platform
import resource
import subprocess
import sys
import time

import numpy as np


def random_lights(n, seed=0):
    """n lights in the unit cube: 40 % parallelograms, 40 % triangles, 20 % points, sides half
    the mean spacing, random orientations, power over 3 decades."""
    from manylights.scene.model import Lights
    rng = np.random.default_rng(seed)
    kind = rng.choice([0, 1, 2], n, p=[0.4, 0.4, 0.2]).astype(np.int32)
    size = 0.5 * n ** (-1 / 3)
    p = rng.random((n, 3))
    e1 = size * rng.standard_normal((n, 3))
    e2 = size * rng.standard_normal((n, 3))
    e1[kind == 2] = 0
    e2[kind == 2] = 0
    emission = 10 ** rng.uniform(-1.5, 1.5, (n, 1)) * np.ones((1, 3))
    return Lights(kind, p, e1, e2, emission)


def mesh_lights(n):
    """An emissive heightfield of about n triangles (2 k^2): coherent, varying normals."""
    from manylights.scene.model import Lights
    k = max(1, int(round((n / 2) ** 0.5)))
    x, y = np.meshgrid(np.linspace(0, 1, k + 1), np.linspace(0, 1, k + 1), indexing="ij")
    z = 0.1 * np.sin(8 * x) * np.cos(6 * y)
    p = np.stack([x, y, z], axis=-1)
    a, b, c, d = p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]
    v0 = np.concatenate([a, a]).reshape(-1, 3)
    v1 = np.concatenate([b, c]).reshape(-1, 3)
    v2 = np.concatenate([c, d]).reshape(-1, 3)
    m = v0.shape[0]
    return Lights(np.ones(m, np.int32), v0, v1 - v0, v2 - v0, np.ones((m, 3)))


SCENES = {"random lights": random_lights, "emissive mesh": mesh_lights}


def one(scene, n, repeat):
    from manylights.lights.tree import build_light_tree
    lights = SCENES[scene](n)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    best, cpu = np.inf, 0.0
    for _ in range(1 if n >= 1_000_000 else repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        tree = build_light_tree(lights)
        wall = time.perf_counter() - t0
        if wall < best:
            best, cpu = wall, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"scene": scene, "lights": len(lights), "seconds": best, "cpu_seconds": cpu,
            "nodes": tree.num_nodes, "depth": tree.depth, "tree_mib": tree.nbytes / 2 ** 20,
            "peak_mib": (peak - base) / 1024}   # ru_maxrss is in KiB on Linux


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--one", nargs=2, metavar=("SCENE", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one[0], int(args.one[1]), args.repeat)))
        return

    print(f"numpy {np.__version__}, python {platform.python_version()}, {platform.machine()}")
    print(f"{'scene':<15}{'lights':>9}{'seconds':>9}{'cpu s':>8}{'Mlight/s':>9}{'nodes':>10}"
          f"{'depth':>6}{'tree MiB':>9}{'peak MiB':>9}")
    for n in args.sizes:
        for scene in SCENES:
            out = subprocess.run([sys.executable, __file__, "--one", scene, str(n),
                                  "--repeat", str(args.repeat)],
                                 capture_output=True, text=True, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"{r['scene']:<15}{r['lights']:>9}{r['seconds']:>9.3f}{r['cpu_seconds']:>8.2f}"
                  f"{r['lights'] / r['seconds'] / 1e6:>9.2f}{r['nodes']:>10}{r['depth']:>6}"
                  f"{r['tree_mib']:>9.1f}{r['peak_mib']:>9.0f}", flush=True)


if __name__ == "__main__":
    main()
