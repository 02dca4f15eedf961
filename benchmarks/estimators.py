"""Each estimator's cost and noise as the number of lights grows.

    python benchmarks/estimators.py [--lights 10,100,1000,10000,100000] [--spp 16] [-o DIR]

For each N, a generated scene (manylights generate: N square lights over four decades of
power above a floor with boxes) is rendered by every estimator at equal samples; time per
sample is kernel seconds / samples, relMSE is against a long reference (ris with tree
candidates, another seed; its own relMSE, estimated from its variance channel, is printed).
Emitters are hidden from the camera so that the error measured is the light-selection
noise, not the pixel-footprint noise of visible emitters, which is the same for every
estimator. relMSE at equal time assumes relMSE proportional to 1/time (unbiased Monte Carlo):
relMSE_at_T = relMSE * t / T, with T the time `uniform` took; time to reach a relMSE target
is t * relMSE / target. Writes estimators.json and estimators.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from manylights.analysis.metrics import relmse
from manylights.generate import ManyLightsSpec, many_lights_xml
from manylights.options import RenderOptions
from manylights.render import DeviceScene, Renderer, render
from manylights.xmlscene import parse_scene_string

ESTIMATORS = {
    "uniform": RenderOptions("uniform"),
    "power": RenderOptions("power"),
    "contribution": RenderOptions("contribution"),
    "contribution-cdf": RenderOptions("contribution-cdf"),
    "tree": RenderOptions("tree"),
    "ris-power": RenderOptions("ris", ris_source="power", candidates=8),
    "ris-tree": RenderOptions("ris", ris_source="tree", candidates=8),
}
# O(N)-per-point estimators are measured up to this many lights (beyond, one sample per
# pixel takes minutes on two cores).
LINEAR_MAX = 10_000
TARGET = 0.01


def scene_for(n: int, width: int, height: int):
    spec = ManyLightsSpec(lights=n, decades=4.0, light_size=0.05, seed=1, width=width,
                          height=height, spp=16)
    scene = parse_scene_string(many_lights_xml(spec), path=f"<generated {n} lights>")
    scene.hide_emitters = True
    return scene


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lights", default="10,100,1000,10000,100000")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--reference-spp", type=int, default=512)
    ap.add_argument("--width", type=int, default=96)
    ap.add_argument("--height", type=int, default=72)
    ap.add_argument("-o", "--output", default="out/bench-estimators")
    args = ap.parse_args(argv)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in [int(x) for x in args.lights.split(",")]:
        t0 = time.perf_counter()
        scene = scene_for(n, args.width, args.height)
        ds = DeviceScene(scene)
        ref = render(scene, spp=args.reference_spp, seed=999,
                     renderer=Renderer(scene, ESTIMATORS["ris-tree"], device_scene=ds))
        ref_err = float(np.mean(ref.variance / (ref.mean**2 + 1e-2)))
        print(f"N={n}: scene and reference in {time.perf_counter() - t0:.1f} s, "
              f"reference relMSE ~{ref_err:.2e}", flush=True)
        for name, opts in ESTIMATORS.items():
            if name.startswith("contribution") and n > LINEAR_MAX:
                continue
            r = Renderer(scene, opts, device_scene=ds)
            render(scene, spp=1, seed=5, renderer=r)  # warm-up
            res = render(scene, spp=args.spp, seed=7, renderer=r)
            m = res.metadata
            samples = m["spp"] * scene.sensor.width * scene.sensor.height
            e = relmse(res.mean, ref.mean)
            rows.append({"lights": n, "estimator": name, "spp": m["spp"],
                         "kernel_seconds": m["kernel_seconds"], "wall_seconds": m["wall_seconds"],
                         "ns_per_sample": 1e9 * m["kernel_seconds"] / samples,
                         "relmse": e, "reference_relmse": ref_err,
                         "time_to_target": m["kernel_seconds"] * e / TARGET,
                         "nonfinite": m["nonfinite_samples"]})
            print(f"  {name:16s} {rows[-1]['ns_per_sample']:10.0f} ns/sample  relMSE {e:.3e}  "
                  f"time to {TARGET}: {rows[-1]['time_to_target']:.2f} s", flush=True)
        t_uniform = next(r["kernel_seconds"] for r in rows if r["lights"] == n and r["estimator"] == "uniform")
        for r in rows:
            if r["lights"] == n:
                r["relmse_at_uniform_time"] = r["relmse"] * r["kernel_seconds"] / t_uniform

    by = {(r["lights"], r["estimator"]): r for r in rows}
    lights = sorted({r["lights"] for r in rows})
    lines = [f"Machine: {platform.node()} ({os.cpu_count()} cores); film {args.width}x{args.height}, "
             f"{args.spp} spp, emitters hidden; reference ris-tree {args.reference_spp} spp.", "",
             "Time per sample (ns, kernel):", "",
             "| estimator | " + " | ".join(f"N={n}" for n in lights) + " |",
             "|---|" + "---|" * len(lights)]
    for name in ESTIMATORS:
        lines.append(f"| {name} | " + " | ".join(
            f"{by[(n, name)]['ns_per_sample']:.0f}" if (n, name) in by else "—" for n in lights) + " |")
    lines += ["", f"relMSE at equal samples ({args.spp} spp) / at uniform's time:", "",
              "| estimator | " + " | ".join(f"N={n}" for n in lights) + " |",
              "|---|" + "---|" * len(lights)]
    for name in ESTIMATORS:
        lines.append(f"| {name} | " + " | ".join(
            f"{by[(n, name)]['relmse']:.3g} / {by[(n, name)]['relmse_at_uniform_time']:.3g}"
            if (n, name) in by else "—" for n in lights) + " |")
    lines += ["", f"Time to relMSE {TARGET} (s, kernel, extrapolated as 1/time):", "",
              "| estimator | " + " | ".join(f"N={n}" for n in lights) + " |",
              "|---|" + "---|" * len(lights)]
    for name in ESTIMATORS:
        lines.append(f"| {name} | " + " | ".join(
            f"{by[(n, name)]['time_to_target']:.3g}" if (n, name) in by else "—" for n in lights) + " |")
    checks = []
    if (10, "tree") in by and (100000, "tree") in by:
        ratio = by[(100000, "tree")]["ns_per_sample"] / by[(10, "tree")]["ns_per_sample"]
        checks.append(f"tree time per sample, 10^5 vs 10 lights: {ratio:.2f}x (target <= 2x)")
    if (1000, "uniform") in by:
        best = min(("tree", "ris-power", "ris-tree"), key=lambda k: by[(1000, k)]["time_to_target"])
        b = by[(1000, best)]["time_to_target"]
        checks.append(f"1,000 lights, best of tree/ris ({best}) reaches relMSE {TARGET} "
                      f"{by[(1000, 'uniform')]['time_to_target'] / b:.1f}x sooner than uniform "
                      f"(target >= 10x) and {by[(1000, 'power')]['time_to_target'] / b:.1f}x sooner "
                      f"than power (target >= 3x)")
    lines += [""] + [f"- {c}" for c in checks]
    (out / "estimators.md").write_text("\n".join(lines) + "\n")
    (out / "estimators.json").write_text(json.dumps(rows, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
