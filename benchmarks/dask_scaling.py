"""Dask scaling on cornell-36 (256x256, direct, `uniform`): samples per second of a plain
single-process render and of LocalClusters of 1 and 2 worker processes, one PoCL thread
each, as ratios; and the overhead per pass against the pass size.

    python benchmarks/dask_scaling.py [--spp 64] [--repeats 2] [--sizes 1,2,4,8,16,32]
                                      [--film 256x256] [--overhead-only] [--json OUT.json]

The plain render runs in this process with PoCL capped to one thread (POCL_MAX_PTHREAD_COUNT
= POCL_CPU_MAX_CU_NUM = 1, set before OpenCL starts), the same cap every worker gets; a
second plain render in a subprocess uses PoCL's default threads (every core) for comparison.
Every figure is the best of `repeats` warm renders (programs built on every worker first).

Overhead per pass, on the 1-worker cluster: 1 - (seconds the worker spent rendering) / (wall
seconds of the render), for passes of k samples per pixel; it holds scheduling, pickling,
moving the (k, P, 3) float32 samples to the client and merging them there, less what
overlaps with the worker's rendering (two passes are in flight per worker).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "cornell-36.xml"


def _plain(spp: int, pass_size: int, repeats: int) -> dict:
    from manylights.renderer.passes import Renderer
    from manylights.renderer.loop import render
    from manylights.scene.mitsuba_xml import load_scene
    scene = load_scene(SCENE)
    r = Renderer(scene, "uniform")
    r.run_pass(0, 0, 1)  # warm-up: PoCL's work-group function
    best = None
    for i in range(repeats):
        t = time.perf_counter()
        res = render(scene, renderer=r, spp=spp, seed=i, pass_size=pass_size)
        dt = time.perf_counter() - t
        best = dt if best is None else min(best, dt)
    return {"seconds": best, "samples_per_second": spp * r.num_pixels / best,
            "device": res.metadata["device"]}


def _cluster(client, scene, spp, pass_size, repeats, in_flight=None) -> dict:
    from manylights.renderer.distributed import render_distributed, warm_up
    warm_up(client, scene, "uniform")
    best = None
    for i in range(repeats):
        work = []
        t = time.perf_counter()
        render_distributed(scene, "uniform", client, spp=spp, seed=i, pass_size=pass_size,
                                 in_flight=in_flight, on_pass=lambda p: work.append(p))
        dt = time.perf_counter() - t
        if best is None or dt < best["seconds"]:
            busy = sum(p["task_seconds"] for p in work)
            best = {"seconds": dt, "passes": len(work), "worker_seconds": busy,
                    "samples_per_second": spp * scene.sensor.width * scene.sensor.height / dt}
    return best


def _film(scene, film: str):
    import copy
    w, h = (int(x) for x in film.lower().split("x"))
    s = copy.deepcopy(scene)
    s.sensor.width, s.sensor.height = w, h
    return s


def _sweep(client, scene, args) -> list[dict]:
    rows = []
    px = scene.sensor.width * scene.sensor.height
    for size in [int(x) for x in args.sizes.split(",")]:
        spp = max(args.spp // 2, 4 * size)
        row = _cluster(client, scene, spp, size, args.repeats)
        row.update(pass_size=size, spp=spp, samples_per_pass=size * px,
                   seconds_per_pass=row["seconds"] / row["passes"],
                   overhead=1.0 - row["worker_seconds"] / row["seconds"])
        rows.append(row)
    return rows


def _threshold(rows):
    under = [r["pass_size"] for r in rows if r["overhead"] < 0.05]
    return under[0] if under else None


def _print_sweep(rows, film):
    print(f"\noverhead per pass, 1 worker, film {film}")
    print(f"{'pass size (spp)':>16s} {'samples/pass':>13s} {'s/pass':>8s} {'worker s/pass':>14s} "
          f"{'overhead':>9s}")
    for r in rows:
        print(f"{r['pass_size']:16d} {r['samples_per_pass']:13d} {r['seconds_per_pass']:8.4f} "
              f"{r['worker_seconds'] / r['passes']:14.4f} {100 * r['overhead']:8.1f}%")
    print(f"overhead under 5 % from pass size: {_threshold(rows)}")


def _overhead_only(args, scene) -> int:
    from manylights.renderer.distributed import open_cluster
    with open_cluster("local:1") as client:
        client.wait_for_workers(1, timeout=60)
        rows = _sweep(client, _film(scene, args.film), args)
    _print_sweep(rows, args.film)
    if args.json:
        Path(args.json).write_text(json.dumps({"film": args.film, "overhead": rows}, indent=2))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--sizes", default="1,2,4,8,16,32", help="pass sizes (spp per pass)")
    ap.add_argument("--pass-size", type=int, default=None,
                    help="pass size of the scaling runs (default: the renderer's, 16 here)")
    ap.add_argument("--film", default="256x256",
                    help="film of the overhead sweep, WxH (a small film: a small pass)")
    ap.add_argument("--overhead-only", action="store_true",
                    help="only the overhead sweep (no plain and 2-worker renders)")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--plain-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.plain_only:  # the subprocess: PoCL's default threads
        print(json.dumps(_plain(args.spp, args.pass_size, args.repeats)))
        return 0

    os.environ.update({"POCL_MAX_PTHREAD_COUNT": "1", "POCL_CPU_MAX_CU_NUM": "1"})
    from manylights.renderer.distributed import open_cluster
    from manylights.renderer.passes import Renderer
    from manylights.scene.mitsuba_xml import load_scene
    scene = load_scene(SCENE)
    k = args.pass_size or Renderer(scene, "uniform").default_pass_size()

    if args.overhead_only:
        return _overhead_only(args, scene)
    env = {k_: v for k_, v in os.environ.items() if not k_.startswith("POCL_")}
    sub = subprocess.run([sys.executable, __file__, "--plain-only", "--spp", str(args.spp),
                          "--pass-size", str(k), "--repeats", str(args.repeats)],
                         env=env, capture_output=True, text=True, check=True)
    plain_all = json.loads(sub.stdout.strip().splitlines()[-1])
    plain1 = _plain(args.spp, k, args.repeats)

    out = {"machine": {"host": platform.node(), "cpus": os.cpu_count(),
                       "load_average": os.getloadavg()},
           "scene": str(SCENE.relative_to(ROOT)), "spp": args.spp, "pass_size": k,
           "device": plain1["device"], "plain_1_thread": plain1,
           "plain_default_threads": plain_all}
    with open_cluster("local:1") as client:
        client.wait_for_workers(1, timeout=60)
        out["cluster_1"] = _cluster(client, scene, args.spp, k, args.repeats)
        out["overhead"] = overhead = _sweep(client, _film(scene, args.film), args)
    with open_cluster("local:2") as client:
        client.wait_for_workers(2, timeout=60)
        out["cluster_2"] = _cluster(client, scene, args.spp, k, args.repeats)

    base = plain1["samples_per_second"]
    out["ratios"] = {"cluster_1 / plain_1_thread": out["cluster_1"]["samples_per_second"] / base,
                     "cluster_2 / plain_1_thread": out["cluster_2"]["samples_per_second"] / base,
                     "cluster_2 / cluster_1": out["cluster_2"]["samples_per_second"]
                     / out["cluster_1"]["samples_per_second"],
                     "plain_default_threads / plain_1_thread":
                         plain_all["samples_per_second"] / base}
    out["overhead_under_5_percent_from_pass_size"] = _threshold(overhead)

    print(f"cornell-36 256x256, {args.spp} spp, pass size {k}, {out['device']}, "
          f"{os.cpu_count()} CPUs, load {out['machine']['load_average'][0]:.1f}")
    rows = [("plain, 1 PoCL thread", plain1), ("plain, default PoCL threads", plain_all),
            ("LocalCluster, 1 worker", out["cluster_1"]),
            ("LocalCluster, 2 workers", out["cluster_2"])]
    print(f"{'':30s} {'seconds':>8s} {'M samples/s':>12s} {'ratio':>6s}")
    for name, r in rows:
        print(f"{name:30s} {r['seconds']:8.2f} {r['samples_per_second'] / 1e6:12.3f} "
              f"{r['samples_per_second'] / base:6.2f}")
    _print_sweep(overhead, args.film)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
