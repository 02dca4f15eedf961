"""Each estimator's cost and noise as the number of lights grows.

    python benchmarks/estimators.py [--lights 10,100,1000,10000,100000] [--spp 16]
                                    [--layouts volume,ceiling] [--sizes fixed,constant-area]
                                    [--variants volume/fixed,ceiling/constant-area]
                                    [--estimators a,b,...] [--repeats 3]
                                    [--reference-spp 512] [--quick] [-o DIR]

For each N, a generated scene (manylights generate: N square lights over four decades of
power above a floor with boxes) is rendered by every estimator at equal samples. The scene
comes in two layouts (--layouts, the generator's `layout`):
- `volume`: the lights scattered through the volume above the floor, the camera above and
  behind them: camera, shadow and BSDF rays cross the cloud of 2N light triangles, and a ray
  crossing a uniform cloud of small objects visits more BVH nodes as N grows (about
  N^(1/3)), whatever the estimator;
- `ceiling`: the lights in a thin layer under a ceiling, the camera below it looking at the
  floor: a shadow ray meets light geometry only at its end, having crossed at most the bottom
  of the layer, and a BSDF ray only crosses the layer, so the light geometry is out of the
  rays' way; what still grows with N is the choice, and the memory the rays and the choice
  walk (at 10^5 lights the BVH, lights and light tree are several times the caches);
and two sizes of the lights (--sizes):
- `fixed`: every light has side 0.05 whatever N, so the total light area grows with N; the
  lights are geometry too (two triangles each in the BVH), and at 10^5 lights they cover the
  region above the floor several times over: every estimator's rays get dearer with N. The
  ceiling cannot hold more than 25,600 such lights (the generator refuses them): those N
  are skipped, and said so;
- `constant-area`: the same total light area (and, in both variants, the same total power)
  at every N, that of the fixed variant at N = 1,000 (side 0.05 sqrt(1000 / N): the
  generator's total_light_area), so that the density of geometry does not grow with N and
  what grows is the cost of choosing a light. At N = 1,000 the two sizes are one scene.
Every pair of a layout and a size is a variant of its own (`ceiling/constant-area`); all
pairs of --layouts and --sizes run, or those named by --variants.
Time per sample is kernel seconds / samples, the median of --repeats renders, every N of a
variant and every estimator taking turns (all its scenes are built first); relMSE is
against a long reference (ris with tree candidates, another seed; its own relMSE, estimated
from its variance channel, is printed; --reference-spp 0 measures time only). Emitters are
hidden from the camera so that the error measured is the light-selection noise, not the
pixel-footprint noise of visible emitters, which is the same for every estimator. relMSE at
equal time assumes relMSE proportional to 1/time (unbiased Monte Carlo): relMSE_at_T =
relMSE * t / T, with T the time `uniform` took; time to reach a relMSE target is
t * relMSE / target. The checks print tree's time per sample at the largest N over its
time at the smallest beside uniform's, in each variant: uniform's ratio is what the
rays cost. --quick renders the constant-area size of both layouts. Writes
estimators.json and estimators.md.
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
from manylights.errors import ManylightsError
from manylights.scene.generate import LAYOUTS, ManyLightsSpec, many_lights_xml
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.renderer.loop import render
from manylights.scene.mitsuba_xml import parse_scene_string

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


# Scene variants: the side of each light.
SIZES = {
    "fixed": "light side 0.05 at every N (total light area grows with N)",
    "constant-area": "total light area 2.5 at every N (side 0.05 sqrt(1000/N))",
}
LAYOUT_NOTES = {
    "volume": "lights through the volume above the floor, the camera above them",
    "ceiling": "lights in a thin layer under a ceiling, the camera below it",
}
FIXED_SIDE = 0.05
CONSTANT_AREA = 1000 * FIXED_SIDE ** 2


def spec_for(n: int, width: int, height: int, size: str = "fixed",
             layout: str = "volume") -> ManyLightsSpec:
    return ManyLightsSpec(lights=n, decades=4.0, light_size=FIXED_SIDE, seed=1, width=width,
                          height=height, spp=16,
                          total_light_area=CONSTANT_AREA if size == "constant-area" else None,
                          layout=layout)


def scene_for(n: int, width: int, height: int, size: str = "fixed", layout: str = "volume"):
    spec = spec_for(n, width, height, size, layout)
    scene = parse_scene_string(many_lights_xml(spec),
                               path=f"<generated {n} lights, {layout}/{size}>")
    scene.hide_emitters = True
    return scene


def _table(title, lights, names, cell):
    lines = ["", title, "", "| estimator | " + " | ".join(f"N={n}" for n in lights) + " |",
             "|---|" + "---|" * len(lights)]
    for name in names:
        lines.append(f"| {name} | " + " | ".join(cell(n, name) for n in lights) + " |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lights", default="10,100,1000,10000,100000")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--reference-spp", type=int, default=512)
    ap.add_argument("--width", type=int, default=96)
    ap.add_argument("--height", type=int, default=72)
    ap.add_argument("--layouts", default=",".join(LAYOUTS))
    ap.add_argument("--sizes", default="fixed,constant-area")
    ap.add_argument("--variants", default=None,
                    help="LAYOUT/SIZE pairs to run (default: every pair of --layouts and --sizes)")
    ap.add_argument("--estimators", default=",".join(ESTIMATORS))
    ap.add_argument("--repeats", type=int, default=3, help="renders timed per estimator (median)")
    ap.add_argument("--quick", action="store_true",
                    help="a smoke run: 10 and 1,000 lights, 48x36, uniform, power and tree, "
                         "constant-area in both layouts")
    ap.add_argument("-o", "--output", default="out/bench-estimators")
    args = ap.parse_args(argv)
    if args.quick:
        args.lights, args.width, args.height = "10,1000", 48, 36
        args.estimators, args.repeats, args.reference_spp = "uniform,power,tree", 1, 64
        args.sizes = "constant-area"
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    names = args.estimators.split(",")
    if args.variants:
        pairs = [v.split("/") for v in args.variants.split(",")]
        if any(len(v) != 2 for v in pairs):
            ap.error(f"--variants takes LAYOUT/SIZE pairs (got {args.variants!r})")
        layouts, sizes = [v[0] for v in pairs], [v[1] for v in pairs]
    else:
        sizes = args.sizes.split(",")
        layouts = args.layouts.split(",")
    for x in names:
        if x not in ESTIMATORS:
            ap.error(f"unknown estimator {x!r}")
    for x in sizes:
        if x not in SIZES:
            ap.error(f"unknown size {x!r} (one of {', '.join(SIZES)})")
    for x in layouts:
        if x not in LAYOUTS:
            ap.error(f"unknown layout {x!r} (one of {', '.join(LAYOUTS)})")
    variants = (list(zip(layouts, sizes)) if args.variants
                else [(layout, size) for layout in layouts for size in sizes])
    quality = args.reference_spp > 0
    rows = []
    skipped = []   # (variant, N, the generator's reason)
    for layout, size in variants:
        variant = f"{layout}/{size}"
        cases = []   # one per N: its scene, reference and renderers, all built before timing
        for n in [int(x) for x in args.lights.split(",")]:
            spec = spec_for(n, args.width, args.height, size, layout)
            try:
                spec.validate()
            except ManylightsError as e:
                skipped.append((variant, n, str(e)))
                print(f"{variant}, N={n}: skipped: {e}", flush=True)
                continue
            t0 = time.perf_counter()
            scene = scene_for(n, args.width, args.height, size, layout)
            ds = DeviceScene(scene)
            ref, ref_err = None, float("nan")
            if quality:
                ref = render(scene, spp=args.reference_spp, seed=999,
                             renderer=Renderer(scene, ESTIMATORS["ris-tree"], device_scene=ds))
                ref_err = float(np.mean(ref.variance / (ref.mean**2 + 1e-2)))
            print(f"{variant}, N={n}: scene and reference in {time.perf_counter() - t0:.1f} s, "
                  f"reference relMSE ~{ref_err:.2e}", flush=True)
            renderers = {}
            for name in names:
                if name.startswith("contribution") and n > LINEAR_MAX:
                    continue
                renderers[name] = Renderer(scene, ESTIMATORS[name], device_scene=ds)
                render(scene, spp=1, seed=5, renderer=renderers[name])  # build and warm up
            cases.append((n, spec, scene, ref, ref_err, renderers))
        # Every N and every estimator turn about, so that a change in the machine's load falls
        # on all alike: the ratios between N (the scaling target's) as well as between
        # estimators are measured side by side.
        results = {(case[0], name): [] for case in cases for name in case[5]}
        for _ in range(max(1, args.repeats)):
            for n, _, scene, _, _, renderers in cases:
                for name, r in renderers.items():
                    results[(n, name)].append(render(scene, spp=args.spp, seed=7, renderer=r))
        for n, spec, scene, ref, ref_err, renderers in cases:
            print(f"{variant}, N={n}:", flush=True)
            for name in renderers:
                res_list = results[(n, name)]
                res = res_list[0]
                m = res.metadata
                samples = m["spp"] * scene.sensor.width * scene.sensor.height
                kernel = float(np.median([x.metadata["kernel_seconds"] for x in res_list]))
                e = relmse(res.mean, ref.mean) if quality else float("nan")
                rows.append({"layout": layout, "size": size, "lights": n, "estimator": name,
                             "spp": m["spp"], "light_side": spec.side,
                             "kernel_seconds": kernel, "wall_seconds": m["wall_seconds"],
                             "kernel_seconds_all": [x.metadata["kernel_seconds"] for x in res_list],
                             "ns_per_sample": 1e9 * kernel / samples,
                             "relmse": e, "reference_relmse": ref_err,
                             "time_to_target": kernel * e / TARGET,
                             "nonfinite": m["nonfinite_samples"]})
                print(f"  {name:16s} {rows[-1]['ns_per_sample']:10.0f} ns/sample  relMSE {e:.3e}  "
                      f"time to {TARGET}: {rows[-1]['time_to_target']:.2f} s", flush=True)
            here = [r for r in rows if r["lights"] == n and r["size"] == size
                    and r["layout"] == layout]
            t_uniform = next((r["kernel_seconds"] for r in here if r["estimator"] == "uniform"),
                             None)
            for r in here:
                if t_uniform:
                    r["relmse_at_uniform_time"] = r["relmse"] * r["kernel_seconds"] / t_uniform
        del cases, results

    lines = [f"Machine: {platform.node()} ({os.cpu_count()} cores, load average "
             f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} at the end); film "
             f"{args.width}x{args.height}, {args.spp} spp, emitters hidden; time per sample the "
             f"median of {args.repeats} renders, every N and estimator turn about"
             + (f"; reference ris-tree {args.reference_spp} spp." if quality else "; no reference.")]
    checks = []
    for layout, size in variants:
        variant = f"{layout}/{size}"
        by = {(r["lights"], r["estimator"]): r for r in rows
              if r["size"] == size and r["layout"] == layout}
        lights = sorted({n for n, _ in by})
        lines += ["", f"### {variant}: {LAYOUT_NOTES[layout]}; {SIZES[size]}"]
        lines += [f"Skipped N={n}: {why}" for v, n, why in skipped if v == variant]
        lines += _table("Time per sample (ns, kernel):", lights, names, lambda n, k: (
            f"{by[(n, k)]['ns_per_sample']:.0f}" if (n, k) in by else "—"))
        if quality:
            lines += _table(f"relMSE at equal samples ({args.spp} spp) / at uniform's time:",
                            lights, names, lambda n, k: (
                                f"{by[(n, k)]['relmse']:.3g} / "
                                f"{by[(n, k)].get('relmse_at_uniform_time', float('nan')):.3g}"
                                if (n, k) in by else "—"))
            lines += _table(f"Time to relMSE {TARGET} (s, kernel, extrapolated as 1/time):",
                            lights, names, lambda n, k: (
                                f"{by[(n, k)]['time_to_target']:.3g}" if (n, k) in by else "—"))
        lo, hi = (lights[0], lights[-1]) if lights else (None, None)
        if lo != hi and (lo, "tree") in by and (hi, "tree") in by:
            ratio = by[(hi, "tree")]["ns_per_sample"] / by[(lo, "tree")]["ns_per_sample"]
            text = (f"{variant}: tree time per sample, N={hi} vs N={lo}: {ratio:.2f}x"
                    + (" (target <= 2x at 10^5 vs 10)" if (lo, hi) == (10, 100000) else ""))
            if (lo, "uniform") in by and (hi, "uniform") in by:
                u = by[(hi, "uniform")]["ns_per_sample"] / by[(lo, "uniform")]["ns_per_sample"]
                text += (f"; uniform {u:.2f}x (the rays alone); tree's extra over uniform "
                         f"{by[(lo, 'tree')]['ns_per_sample'] - by[(lo, 'uniform')]['ns_per_sample']:.0f}"
                         f" -> {by[(hi, 'tree')]['ns_per_sample'] - by[(hi, 'uniform')]['ns_per_sample']:.0f}"
                         " ns")
            checks.append(text)
        if quality and all((1000, k) in by for k in ("uniform", "power", "tree", "ris-power",
                                                      "ris-tree")):
            best = min(("tree", "ris-power", "ris-tree"),
                       key=lambda k: by[(1000, k)]["time_to_target"])
            b = by[(1000, best)]["time_to_target"]
            checks.append(f"{variant}: 1,000 lights, best of tree/ris ({best}) reaches relMSE "
                          f"{TARGET} {by[(1000, 'uniform')]['time_to_target'] / b:.1f}x sooner than "
                          f"uniform (target >= 10x) and "
                          f"{by[(1000, 'power')]['time_to_target'] / b:.1f}x sooner than power "
                          f"(target >= 3x)")
    lines += [""] + [f"- {c}" for c in checks]
    (out / "estimators.md").write_text("\n".join(lines) + "\n")
    (out / "estimators.json").write_text(json.dumps(rows, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
