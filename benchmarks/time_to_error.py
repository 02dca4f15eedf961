"""Time to a given error, each estimator swept in spp until it gets there, side by side.

    python benchmarks/time_to_error.py [--scenes rooms-1k,rooms-10k,cornell-36,many-1000,FILE.xml]
        [--estimators power,tree,ris,learned] [--target 0.01] [--seeds 3]
        [--reference-spp 4096] [--reference-estimator learned] [--max-spp 4096] [-o DIR]

For every scene at its own image size and every estimator: renders of 1, 2, 4, ... spp,
`--seeds` independent seeds each, until the mean relMSE falls below half the target (or
--max-spp). The time to the target is interpolated on the log-log curve of mean relMSE
against mean seconds between the two measured budgets that bracket it, never extrapolated
(an estimator that never gets below the target in the sweep gets no time, and says so).
Seconds are render seconds: kernel seconds, and for the learned estimator the host's table
updates and counting between passes too (its training is part of its render time); wall
seconds and the one-off start-up (building the light structures and compiling the program,
measured by a warm-up render of one pass that is not counted) are in their own columns.
relMSE at equal time: each estimator's relMSE interpolated at the time `tree` took to reach
the target. The visible share is the fraction of shadow rays
that reached their light (render records' shadow_rays and shadow_rays_blocked), taken at
the largest budget.

The reference: a long render (--reference-spp) of --reference-estimator with another seed,
kept in DIR/ref-SCENE-SPP.exr and reused; its own relMSE is estimated from its variance of
the mean, printed beside the table (it must be well below the target for the times to mean
anything). Emitters are hidden from the camera, so that the error is the light-selection
noise. Writes DIR/time_to_error.json and .md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_common import machine, markdown_table  # noqa: E402

from manylights.analysis.metrics import relmse  # noqa: E402
from manylights.renderer.loop import render  # noqa: E402
from manylights.renderer.options import RenderOptions  # noqa: E402
from manylights.renderer.passes import DeviceScene  # noqa: E402
from manylights.scene.mitsuba_xml import load_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def options_for(name: str) -> RenderOptions:
    if name == "ris":
        return RenderOptions("ris", ris_source="tree", candidates=8)
    return RenderOptions(name)


def reference(scene, path: Path, name: str, spp: int, ds: DeviceScene):
    """The reference image and its own relMSE (from its variance of the mean), rendered once
    and kept in `path` (.npz)."""
    if not path.is_file():
        res = render(scene, options_for(name), spp=spp, seed=1 << 20,
                     renderer=ds.renderer(options_for(name)), progress=True)
        np.savez(path, mean=res.mean, variance=res.variance)
    with np.load(path) as f:
        mean, var = f["mean"], f["variance"]
    return mean, float(np.mean(var / (mean * mean + 1e-2)))


def interpolate_time(times, errors, target):
    """Seconds at which the log-log curve of (time, error) crosses target, between the two
    measured points that bracket it; None if no pair does."""
    for (t0, e0), (t1, e1) in zip(zip(times, errors), zip(times[1:], errors[1:])):
        if e0 >= target >= e1 and e0 > 0 and e1 > 0 and e0 != e1:
            a = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(t0) + a * (math.log(t1) - math.log(t0)))
    return None


def interpolate_error(times, errors, at):
    """relMSE at `at` seconds on the log-log curve, between measured points only."""
    for (t0, e0), (t1, e1) in zip(zip(times, errors), zip(times[1:], errors[1:])):
        if t0 <= at <= t1 and e0 > 0 and e1 > 0:
            a = (math.log(at) - math.log(t0)) / (math.log(t1) - math.log(t0)) if t1 > t0 else 0
            return math.exp(math.log(e0) + a * (math.log(e1) - math.log(e0)))
    return None


def sweep(scene, ds, name, ref, target, seeds, max_spp):
    opts = options_for(name)
    r = ds.renderer(opts)
    t0 = time.perf_counter()
    render(scene, opts, spp=1, seed=999, renderer=r)       # warm-up: not counted
    startup = time.perf_counter() - t0 + sum(ds.structure_seconds.values()) + r.compile_seconds
    points = []
    spp = 1
    while spp <= max_spp:
        errs, kern, wall, cast, blocked = [], [], [], 0, 0
        for s in range(seeds):
            res = render(scene, opts, spp=spp, seed=s, renderer=r)
            errs.append(relmse(res.mean, ref))
            # The learned estimator's table updates and counting run on the host between
            # passes: part of its render time.
            kern.append(res.metadata["kernel_seconds"]
                        + res.metadata.get("learned_update_seconds", 0.0)
                        + res.metadata.get("learned_count_seconds", 0.0))
            wall.append(res.metadata["wall_seconds"])
            cast += res.metadata.get("shadow_rays", 0)
            blocked += res.metadata.get("shadow_rays_blocked", 0)
        points.append({"spp": spp, "relmse": float(np.mean(errs)),
                       "relmse_sd": float(np.std(errs, ddof=1)) if seeds > 1 else 0.0,
                       "kernel_seconds": float(np.mean(kern)), "wall_seconds": float(np.mean(wall)),
                       "visible_share": (1 - blocked / cast) if cast else None})
        print(f"  {name:8s} {spp:5d} spp relMSE {points[-1]['relmse']:.4g} "
              f"{points[-1]['kernel_seconds']:.3f} s", file=sys.stderr, flush=True)
        if points[-1]["relmse"] < target / 2:
            break
        spp *= 2
    return {"startup_seconds": startup, "points": points}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="rooms-1k,rooms-10k,cornell-36,many-1000")
    ap.add_argument("--estimators", default="power,tree,ris,learned")
    ap.add_argument("--target", type=float, default=0.01)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--reference-spp", type=int, default=4096)
    ap.add_argument("--reference-estimator", default="learned")
    ap.add_argument("--max-spp", type=int, default=4096)
    ap.add_argument("-o", "--output", default="out/time_to_error")
    args = ap.parse_args(argv)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    names = args.estimators.split(",")
    result = {"machine": machine(), "target": args.target, "seeds": args.seeds,
              "command": "python benchmarks/time_to_error.py " + " ".join(argv or sys.argv[1:]),
              "scenes": {}}
    rows = []
    for sname in args.scenes.split(","):
        path = Path(sname) if sname.endswith(".xml") else ROOT / "scenes" / f"{sname}.xml"
        sname = path.stem
        scene = load_scene(path)
        scene.hide_emitters = True
        ds = DeviceScene(scene)
        ref, ref_err = reference(scene, out / f"ref-{sname}-{args.reference_spp}.npz",
                                 args.reference_estimator, args.reference_spp, ds)
        print(f"{sname}: {len(scene.lights)} lights, reference relMSE {ref_err:.2e}",
              file=sys.stderr)
        per = {n: sweep(scene, ds, n, ref, args.target, args.seeds, args.max_spp) for n in names}
        result["scenes"][sname] = {"reference_relmse": ref_err, "estimators": per}
        tts = {}
        for n, s in per.items():
            t = [p["kernel_seconds"] for p in s["points"]]
            e = [p["relmse"] for p in s["points"]]
            tts[n] = interpolate_time(t, e, args.target)
        t_tree = tts.get("tree")
        for n, s in per.items():
            t = [p["kernel_seconds"] for p in s["points"]]
            e = [p["relmse"] for p in s["points"]]
            w = [p["wall_seconds"] for p in s["points"]]
            rows.append({
                "scene": sname, "lights": len(scene.lights), "estimator": n,
                "relMSE at 1 spp": e[0],
                "time to target (s)": tts[n],
                "wall to target (s)": interpolate_time(w, e, args.target),
                "x tree": (tts[n] / t_tree) if tts[n] and t_tree else None,
                "relMSE at tree's time": interpolate_error(t, e, t_tree) if t_tree else None,
                "visible share": s["points"][-1]["visible_share"],
                "start-up (s)": s["startup_seconds"],
            })
    result["rows"] = rows
    md = [f"# Time to relMSE {args.target}", "", f"`{result['command']}`", "",
          markdown_table(rows), ""]
    (out / "time_to_error.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "time_to_error.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
