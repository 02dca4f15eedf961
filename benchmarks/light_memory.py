"""Peak host memory of a 10^6-light scene with the `tree` estimator (target: at most
1 GB), built through the Python API (no scene file), stage by stage:

1. the scene: N square area lights facing down over a floor (as `manylights generate`
   places them, with the total light area of its 1,000-light scene), each light also two
   triangles of geometry, as the XML parser makes them;
2. DeviceScene: the geometry BVH (manylights.accel.bvh) and the upload of the scene's buffers;
3. ensure_structures(("tree",)): the light tree (manylights.lights.tree) and its upload;
4. one render pass of 1 sample per pixel on a small film with the `tree` estimator.

    python benchmarks/light_memory.py [--lights 1000000] [--quick] [-o DIR]

Each measurement runs in a fresh subprocess: one without tracemalloc reads the process's
peak resident memory (ru_maxrss, which includes what PoCL allocates outside Python; on a CPU
device its buffers are host memory) after each stage; a second one with tracemalloc reads
the peak of numpy's and Python's allocations during each stage (above what was held before
it), so the builders' transient arrays are seen. Bytes per light are those peaks divided by
N. The target is checked against the whole process's peak resident memory, imports and the
OpenCL runtime included.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import machine, section, section_markdown  # noqa: E402

MiB = float(1 << 20)
GB = 1e9
TARGET_BYTES = 1 * GB
STAGES = ("scene", "device_scene", "tree", "render")


def many_lights_scene(n: int, seed: int = 1, total_area: float = 2.5):
    """A scene of n square lights (side sqrt(total_area / n)) over four decades of power above
    a floor, made with the API: manylights.scene.model's arrays, no parser."""
    from manylights.scene.model import LIGHT_PARALLELOGRAM, Lights, Material, Scene, Sensor
    from manylights.scene.transform import lookat

    rng = np.random.default_rng(seed)
    side = math.sqrt(total_area / n)
    centre = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(0.6, 2.5, n),
                              rng.uniform(-4, 4, n)])
    e1 = np.tile([side, 0.0, 0.0], (n, 1))
    e2 = np.tile([0.0, 0.0, side], (n, 1))       # normal cross(e1, e2) = -y: facing down
    p = centre - 0.5 * (e1 + e2)
    scale = 10.0 ** rng.uniform(0, 4, n)
    scale *= 20.0 / (scale.sum() * side * side)
    lights = Lights(np.full(n, LIGHT_PARALLELOGRAM, np.int32), p, e1, e2,
                    scale[:, None] * rng.uniform(0.6, 1.0, (n, 3)))
    # Two triangles per light, (p, p+e1, p+e1+e2) and (p, p+e1+e2, p+e2), then the floor.
    q = np.stack([p, p + e1, p + e1 + e2, p + e2], axis=1)
    tris = q[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3, 3)
    floor = np.array([[[-6, 0, -6], [-6, 0, 6], [6, 0, 6]], [[-6, 0, -6], [6, 0, 6], [6, 0, -6]]],
                     np.float64)
    triangles = np.concatenate([tris, floor])
    tri_light = np.concatenate([np.arange(n, dtype=np.int32).repeat(2), [-1, -1]]).astype(np.int32)
    tri_material = np.concatenate([np.zeros(2 * n, np.int32), [1, 1]]).astype(np.int32)
    materials = [Material(np.zeros(3), name="black"), Material(np.full(3, 0.7), name="floor")]
    to_world = lookat(np.array([0.0, 4.4, 7.6]), np.array([0.0, 0.3, 0.0]), np.array([0.0, 1, 0]))
    sensor = Sensor(to_world, 55.0, "x", 32, 24, 1)
    return Scene(path=None, sensor=sensor, materials=materials, triangles=triangles,
                 tri_material=tri_material, tri_light=tri_light, lights=lights, hide_emitters=True)


def _child(n: int, traced: bool) -> dict:
    """Run the stages in this process; what each cost."""
    import tracemalloc

    from manylights.renderer.device import get_context
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.passes import DeviceScene, Renderer
    from manylights.renderer.loop import render

    get_context()                                   # the OpenCL runtime is not the scene's
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    out = {"lights": n, "traced": traced, "rss_before": rss0, "stages": {}}
    if traced:
        tracemalloc.start()
    held = {}

    def stage(name, fn):
        if traced:
            base = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
        t0 = time.perf_counter()
        held[name] = fn()
        rec = {"seconds": time.perf_counter() - t0,
               "rss_peak": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}
        if traced:
            cur, peak = tracemalloc.get_traced_memory()
            rec.update(traced_held_before=base, traced_peak_above=peak - base, traced_after=cur)
        out["stages"][name] = rec

    stage("scene", lambda: many_lights_scene(n))
    scene = held["scene"]
    stage("device_scene", lambda: DeviceScene(scene))
    ds = held["device_scene"]
    stage("tree", lambda: ds.ensure_structures(("tree",)))
    opts = RenderOptions("tree")
    stage("render", lambda: render(scene, spp=1, seed=0,
                                   renderer=Renderer(scene, opts, device_scene=ds)))
    res = held["render"]
    out["finite"] = bool(np.isfinite(res.mean).all())
    return out


def measure(n: int) -> dict:
    """Both subprocesses for n lights: {'rss': child record, 'traced': child record}."""
    got = {}
    for traced in (False, True):
        cmd = [sys.executable, __file__, "--child", str(n)] + (["--traced"] if traced else [])
        r = subprocess.run(cmd, capture_output=True, text=True, check=True)
        got["traced" if traced else "rss"] = json.loads(r.stdout.strip().splitlines()[-1])
    return got


def rows_for(got: dict) -> list[dict]:
    n = got["rss"]["lights"]
    rss, tr = got["rss"]["stages"], got["traced"]["stages"]
    before = got["rss"]["rss_before"]
    rows = []
    for s in STAGES:
        rows.append({"lights": n, "stage": s, "seconds": round(rss[s]["seconds"], 2),
                     "process peak RSS (MiB)": round(rss[s]["rss_peak"] / MiB, 1),
                     "RSS growth per light (B)": round((rss[s]["rss_peak"] - before) / n, 1),
                     "traced peak above held (MiB)": round(tr[s]["traced_peak_above"] / MiB, 1),
                     "traced peak per light (B)": round(tr[s]["traced_peak_above"] / n, 1),
                     "traced held after (MiB)": round(tr[s]["traced_after"] / MiB, 1)})
    return rows


def run(quick: bool = False, lights: int | None = None) -> dict:
    n = lights or (100_000 if quick else 1_000_000)
    got = measure(n)
    rows = rows_for(got)
    peak = got["rss"]["stages"]["render"]["rss_peak"]
    notes = [f"{n:,} lights through the API (no scene file), tree estimator, a 32x24 pass of "
             f"1 spp; the process's resident memory before the scene (Python, numpy, pyopencl, "
             f"the OpenCL context): {got['rss']['rss_before'] / MiB:.0f} MiB",
             f"whole-process peak resident memory {peak / MiB:.0f} MiB = {peak / GB:.3f} GB "
             f"(target <= {TARGET_BYTES / GB:g} GB: {'met' if peak <= TARGET_BYTES else 'NOT met'}"
             + ("" if n == 1_000_000 else "; measured at fewer than 10^6 lights") + ")",
             "RSS rows: ru_maxrss after each stage, in a process without tracemalloc; traced rows: "
             "tracemalloc's peak during the stage above what was held when it began",
             f"render finite: {got['rss']['finite']}"]
    return section(f"Host memory of {n:,} lights with the tree estimator", rows, notes,
                   peak_rss_bytes=peak, target_met=peak <= TARGET_BYTES, machine=machine())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lights", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="10^5 lights")
    ap.add_argument("-o", "--output", default=None)
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--traced", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        print(json.dumps(_child(args.child, args.traced)))
        return 0
    result = run(args.quick, args.lights)
    md = section_markdown(result)
    print(md)
    if args.output:
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        (out / "light_memory.json").write_text(json.dumps(result, indent=2) + "\n")
        (out / "light_memory.md").write_text(md)
    return 0 if result["target_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
