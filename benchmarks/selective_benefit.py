"""What selective rendering buys: the foveated and variance-driven plans of scenes/plans/
against uniform allocations, and adaptive sampling against the same.

For each scene: a reference (a long render of an unbiased estimator, another seed); the
variance-driven plan at a range of budgets (its regions choose their estimator among the
plan's candidates: power, ris, ris with 4 candidates); uniform renders at a few spp with
the plan's default estimator (power: the baseline) and with each candidate (the best of
them, by relMSE x seconds, is the "best single estimator": against it the plan gains by
allocation and per-region choice only); the foveated plan; adaptive sampling at one
target. Each configuration is rendered with several seeds, the seeds outermost so that
other work on a shared machine falls on every configuration alike: relMSE (mean over
pixels and channels of (x - ref)^2 / (ref^2 + 1e-2)) is averaged over them, wall and
kernel seconds are their minimum (other work only adds time; the median is in the JSON).
The plan's wall time includes its trial and pilot. The time and the samples with which the
plan matches a uniform allocation's relMSE are read off the plan's (seconds, relMSE) and
(spp, relMSE) curves, linearly in log-log between measured points
(manylights.analysis.metrics.time_to_target_detail), never extrapolated ("first-point":
the plan's cheapest run already does better, so the time is an upper bound).

    python benchmarks/selective_benefit.py [--size 128] [--seeds 5] [--json OUT.json]

References take minutes; they are kept in --cache (a temporary folder by default), keyed by
scene, size, spp, seed and the program's cache key.

Scenes: cornell-36 (the canonical scene, 36 lights over two decades) and cornell-1000 (its
geometry with the ceiling lights replaced by a 40 x 25 grid of 1,000 small lights whose
powers are log-uniform over four decades, built here through the API).
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from manylights.selective.allocation import option_label
from manylights.analysis.metrics import expected_relmse, relmse, time_to_target_detail
from manylights.renderer.options import RenderOptions
from manylights.selective.plan import load_plan
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.renderer.loop import render
from manylights.scene.model import LIGHT_PARALLELOGRAM, Lights, Scene
from manylights.selective.render import render_adaptive, render_selective
from manylights.scene.mitsuba_xml import load_scene

ROOT = Path(__file__).resolve().parents[1]
PLANS = ROOT / "scenes" / "plans"
# The estimator of the uniform renders the foveated plan and adaptive sampling are measured
# against, and of the variance plan's [default] (its baseline).
ESTIMATOR = "power"


def cornell_many(base: Scene, nx: int = 40, nz: int = 25, decades: float = 4.0,
                 size: float = 0.03, seed: int = 0) -> Scene:
    """cornell-36's geometry with its lights replaced by an nx x nz grid of size x size
    lights facing down under the ceiling, powers log-uniform over `decades`, tinted, the
    total power that of the original lights."""
    s = copy.deepcopy(base)
    keep = s.tri_light < 0
    black = int(s.tri_material[~keep][0])
    n = nx * nz
    rng = np.random.default_rng(seed)
    xs = (np.arange(nx) + 0.5) / nx * 1.8 - 0.9
    zs = (np.arange(nz) + 0.5) / nz * 1.8 - 0.9
    cx, cz = (a.ravel() for a in np.meshgrid(xs, zs, indexing="ij"))
    p = np.column_stack([cx - size / 2, np.full(n, 1.999), cz - size / 2])
    e1 = np.tile([size, 0.0, 0.0], (n, 1))     # cross(e1, e2) = -y: facing down
    e2 = np.tile([0.0, 0.0, size], (n, 1))
    radiance = 10.0 ** rng.uniform(0, decades, n)[:, None] * rng.uniform(0.7, 1.0, (n, 3))
    total = (base.lights.emission.mean(axis=1) * base.lights.area).sum()
    radiance *= total / (radiance.mean(axis=1) * size * size).sum()
    s.lights = Lights(np.full(n, LIGHT_PARALLELOGRAM, np.int32), p, e1, e2, radiance)
    quads = np.stack([p, p + e1, p + e1 + e2, p + e2], axis=1)
    s.triangles = np.concatenate([s.triangles[keep], quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    s.tri_material = np.concatenate([s.tri_material[keep], np.full(2 * n, black, np.int32)])
    s.tri_light = np.concatenate([s.tri_light[keep], np.arange(n), np.arange(n)]).astype(np.int32)
    s.path = f"<cornell-{n}: cornell-36 geometry, {n} lights over {decades:g} decades>"
    return s


SCENES = {
    "cornell-36": lambda: load_scene(ROOT / "scenes" / "cornell-36.xml"),
    "cornell-1000": lambda: cornell_many(load_scene(ROOT / "scenes" / "cornell-36.xml")),
    # `manylights generate -n 1000` (scenes/many-1000.xml): lights through the volume, a fifth
    # of them enclosed, 4:3.
    "many-1000": lambda: load_scene(ROOT / "scenes" / "many-1000.xml"),
}


def set_size(scene: Scene, size: int) -> None:
    """`size` pixels wide, the scene's own aspect kept (the Cornell scenes are square)."""
    w, h = scene.sensor.width, scene.sensor.height
    scene.sensor.width, scene.sensor.height = size, max(1, round(size * h / w))
# The reference: RIS (another unbiased estimator), another seed, many samples. Pixels that
# see the edge of a light (radiance ~60 over part of the pixel) dominate relMSE whatever the
# estimator, and only samples per pixel reduce their noise: 64 spp of `all` differ from
# each other by a relMSE of 0.02 on cornell-36, as much as the renders being measured.
REF_ESTIMATOR, REF_SPP, REF_SEED = "ris", 4096, 1000


def reference(name: str, scene: Scene, spp: int, cache: Path | None):
    """The reference render's mean, from the cache when the same program made it."""
    from manylights.renderer.program import render_program_spec
    key = render_program_spec(scene, REF_ESTIMATOR).cache_key()
    path = cache / f"{name}-{scene.sensor.width}x{scene.sensor.height}-{REF_ESTIMATOR}-" \
                   f"{spp}-{REF_SEED}-{key}.npz" if cache else None
    if path is not None and path.exists():
        z = np.load(path)
        return z["mean"], z["variance"], float(z["seconds"])
    t0 = time.perf_counter()
    ref = render(scene, REF_ESTIMATOR, spp=spp, seed=REF_SEED)
    seconds = time.perf_counter() - t0
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, mean=ref.mean, variance=ref.variance, seconds=seconds)
    return ref.mean, ref.variance, seconds


class Bench:
    def __init__(self, scene: Scene, ref: np.ndarray, seeds: int):
        self.scene, self.ref, self.seeds = scene, ref, seeds
        self.ds = DeviceScene(scene)
        self.options = RenderOptions(ESTIMATOR)
        self.renderers = {}
        self.renderer = self.renderer_for(self.options)
        self.pixels = scene.sensor.width * scene.sensor.height

    def renderer_for(self, options: RenderOptions) -> Renderer:
        if options not in self.renderers:
            r = self.renderers[options] = Renderer(self.scene, options, device_scene=self.ds)
            render(self.scene, spp=1, renderer=r)      # first launch: machine code
        return self.renderers[options]

    def measure_all(self, configs):
        """Render every config fn(seed) for each seed, the seeds outermost, so that other
        work on a shared machine falls on all configurations alike. Per config: mean relMSE
        (whole image, and inside its `roi` mask), fastest seconds of the seeds."""
        runs = [[] for _ in configs]
        for k in range(self.seeds):
            for c, out in zip(configs, runs):
                t0 = time.perf_counter()
                res = c["fn"](1 + k)
                out.append((res, time.perf_counter() - t0))
        rows = []
        for c, got in zip(configs, runs):
            row = {"method": c["label"], **c.get("info", {}),
                   "relmse": statistics.fmean(relmse(r.mean, self.ref) for r, _ in got),
                   "relmse_per_seed": [relmse(r.mean, self.ref) for r, _ in got],
                   # The fastest of the seeds: on a shared machine other work only adds time.
                   "seconds": min(w for _, w in got),
                   "median_seconds": statistics.median(w for _, w in got),
                   "kernel_seconds": min(r.metadata["kernel_seconds"] for r, _ in got),
                   "samples": statistics.fmean(r.metadata.get("rendered_samples", r.metadata.get(
                       "samples", int(r.samples.sum()))) for r, _ in got)}
            row["mean_spp"] = row["samples"] / self.pixels
            mask = c.get("roi")
            if mask is not None:
                row["relmse_roi"] = statistics.fmean(relmse(r.mean[mask], self.ref[mask])
                                                     for r, _ in got)
                row["roi_pixels"] = int(mask.sum())
            if "region_spp" in c:
                row["region_spp"] = c["region_spp"](got[0][0])
            rows.append(row)
        return rows

    def uniform(self, spp, options=None, roi=None, label=None):
        spp = max(1, int(round(spp)))
        options = options or self.options
        r = self.renderer_for(options)
        return {"label": label or f"uniform {option_label(options, RenderOptions())}",
                "fn": lambda seed: render(self.scene, spp=spp, seed=seed, renderer=r),
                "roi": roi, "info": {"spp": spp, "estimator": option_label(options,
                                                                          RenderOptions())}}

    def plan(self, label, plan, roi=None, **info):
        return {"label": label, "roi": roi, "info": info,
                "fn": lambda seed: render_selective(self.scene, plan, seed=seed,
                                                    device_scene=self.ds),
                "region_spp": lambda res: [
                    f"{r['spp']}:{r['estimator']}" + (f"{r['candidates']}" if r.get(
                        "candidates") else "") for r in res.regions]}


def top_regions(plan, share=0.2):
    """The variance plan's regions above the (1 - share) quantile of the pilot's error."""
    q = list(plan.map.quantiles)
    first = 1 + max(i for i, v in enumerate(q) if v <= 1 - share + 1e-9)
    return lambda res: res.region >= first


def match(plan_rows, u):
    """Time and samples with which the plan reaches the uniform row u's relMSE."""
    same = next((v for v in plan_rows if v["budget"] == u["spp"]), None)
    t = time_to_target_detail([v["seconds"] for v in plan_rows],
                              [v["relmse"] for v in plan_rows], u["relmse"])
    n = time_to_target_detail([v["mean_spp"] for v in plan_rows],
                              [v["relmse"] for v in plan_rows], u["relmse"])
    return {"uniform": u["method"], "uniform_spp": u["spp"], "uniform_relmse": u["relmse"],
            "uniform_seconds": u["seconds"],
            "plan_relmse_same_samples": same and same["relmse"],
            "plan_roi_relmse_same_samples": same and same.get("relmse_roi"),
            "uniform_roi_relmse": u.get("relmse_roi"),
            "plan_seconds_same_samples": same and same["seconds"],
            "plan_seconds_to_match": t.seconds, "how": t.how,
            "time_ratio": (t.seconds / u["seconds"]) if t.seconds else None,
            "plan_spp_to_match": n.seconds, "how_spp": n.how,
            "samples_ratio": (n.seconds / u["spp"]) if n.seconds else None}


def bench_scene(name, size, seeds, budgets, plan_budgets, target, ref_spp, cache):
    scene = SCENES[name]()
    set_size(scene, size)
    print(f"\n{name}: {len(scene.lights)} lights, {scene.sensor.width}x{scene.sensor.height}; "
          f"reference: {REF_ESTIMATOR} "
          f"{ref_spp} spp ...", file=sys.stderr, flush=True)
    ref, ref_var, ref_seconds = reference(name, scene, ref_spp, cache)
    ref_info = {"estimator": REF_ESTIMATOR, "spp": ref_spp, "seed": REF_SEED,
                "seconds": ref_seconds, "expected_relmse": expected_relmse(ref_var, ref)}
    b = Bench(scene, ref, seeds)
    out = {"scene": name, "lights": len(scene.lights), "size": size,
           "width": scene.sensor.width, "height": scene.sensor.height, "reference": ref_info,
           "device": str(b.ds.device_info)}

    # The variance-driven plan over a range of budgets against uniform allocations of the
    # plan's default estimator (the baseline) and of each of its candidates.
    vplan = load_plan(PLANS / "variance.toml")
    default = vplan.default_options(RenderOptions())
    cands = [default] + [o for o in vplan.map.candidate_options(default) if o != default]
    # One ROI for every comparison: the top regions of a first run's map (also a warm-up).
    first = render_selective(scene, vplan, seed=0, device_scene=b.ds)
    mask = top_regions(vplan)(first)
    configs = [b.plan("variance plan", replace(vplan, budget=B, regions=dict(vplan.regions)),
                      roi=mask, budget=B) for B in plan_budgets]
    configs += [b.uniform(B, o, roi=mask) for o in cands for B in budgets]
    rows = b.measure_all(configs)
    vrows, urows = rows[:len(plan_budgets)], rows[len(plan_budgets):]
    by_est = {}
    for u in urows:
        by_est.setdefault(u["estimator"], []).append(u)
    # The best single estimator: the lowest relMSE x seconds of its uniform renders.
    best = min(by_est, key=lambda e: statistics.fmean(u["relmse"] * u["seconds"]
                                                      for u in by_est[e]))
    out["variance"] = {"plan": vrows, "uniform": urows, "baseline": option_label(default, RenderOptions()), "best_single": best,
                       "matches": [match(vrows, u) for u in urows]}

    # Foveated plan against uniform with its total samples; ROI: the fovea (region 0).
    fplan = load_plan(PLANS / "foveated.toml")
    fovea = fplan.region_map(scene.sensor.width, scene.sensor.height) == 0
    frow, = b.measure_all([b.plan("foveated plan", fplan, roi=fovea)])
    fu, = b.measure_all([b.uniform(frow["samples"] / b.pixels, roi=fovea)])
    out["foveated"] = {"plan": frow, "uniform": fu}

    # Adaptive sampling against uniform with its total samples.
    max_spp = 4 * max(budgets)
    arow, = b.measure_all([{"label": "adaptive", "info": {"target": target, "max_spp": max_spp},
                            "fn": lambda seed: render_adaptive(
                                scene, target, b.options, seed=seed, pilot_spp=8,
                                max_spp=max_spp, device_scene=b.ds)}])
    ares = render_adaptive(scene, target, b.options, seed=1, pilot_spp=8, max_spp=max_spp,
                           device_scene=b.ds)
    arow["converged_fraction"] = ares.metadata["adaptive"]["converged_fraction"]
    au, = b.measure_all([b.uniform(arow["samples"] / b.pixels)])
    out["adaptive"] = {"plan": arow, "uniform": au}
    return out


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def print_scene(r):
    v = r["variance"]
    print(f"\n## {r['scene']} ({r['lights']} lights, {r['width']}x{r['height']}; reference "
          f"{r['reference']['estimator']} {r['reference']['spp']} spp, its own expected relMSE "
          f"{r['reference']['expected_relmse']:.2e}; baseline estimator {v['baseline']}, "
          f"best single estimator {v['best_single']})")
    print(f"{'method':<24}{'mean spp':>9}{'relMSE':>10}{'relMSE ROI':>12}{'wall s':>8}"
          f"{'kernel s':>10}  region spp:estimator")
    rows = (v["uniform"] + v["plan"] + [r["foveated"]["plan"], r["foveated"]["uniform"],
                                        r["adaptive"]["plan"], r["adaptive"]["uniform"]])
    for x in rows:
        print(f"{x['method']:<24}{x['mean_spp']:>9.1f}{x['relmse']:>10.5f}"
              f"{fmt(x.get('relmse_roi'), '12.5f') if 'relmse_roi' in x else '-':>12}"
              f"{x['seconds']:>8.2f}{x['kernel_seconds']:>10.2f}  {' '.join(x.get('region_spp', ''))}")
    for m in v["matches"]:
        ratio = m["time_ratio"]
        tag = (" [baseline]" if m["uniform"].endswith(" " + v["baseline"]) else "") + \
              (" [best single]" if m["uniform"].endswith(" " + v["best_single"]) else "")
        print(f"variance plan vs {m['uniform']} {m['uniform_spp']} spp{tag} (relMSE "
              f"{m['uniform_relmse']:.5f}, {m['uniform_seconds']:.2f} s): same samples -> relMSE "
              f"{fmt(m['plan_relmse_same_samples'], '.5f')}; reaches it in "
              f"{fmt(m['plan_seconds_to_match'], '.2f')} s ({m['how']}) = "
              f"{fmt(ratio, '.2f')} x the uniform time, with "
              f"{fmt(m['plan_spp_to_match'], '.1f')} spp = {fmt(m['samples_ratio'], '.2f')} x "
              f"the samples")
    f, fu = r["foveated"]["plan"], r["foveated"]["uniform"]
    print(f"foveated vs uniform {fu['spp']} spp: fovea relMSE {f['relmse_roi']:.5f} vs "
          f"{fu['relmse_roi']:.5f} ({fu['relmse_roi'] / f['relmse_roi']:.2f} x lower), whole "
          f"image {f['relmse']:.5f} vs {fu['relmse']:.5f}")
    a, au = r["adaptive"]["plan"], r["adaptive"]["uniform"]
    print(f"adaptive (target {a['target']}) vs uniform {au['spp']} spp: relMSE {a['relmse']:.5f}"
          f" vs {au['relmse']:.5f}, {a['seconds']:.2f} s vs {au['seconds']:.2f} s, "
          f"{a['converged_fraction']:.0%} of pixels at the target")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--size", type=int, default=128, help="image side in pixels (default 128)")
    ap.add_argument("--seeds", type=int, default=5, help="renders per configuration")
    ap.add_argument("--reference-spp", type=int, default=REF_SPP)
    ap.add_argument("--cache", type=Path,
                    default=Path(tempfile.gettempdir()) / "manylights-selective-benefit",
                    help="folder for reference renders ('' for none)")
    ap.add_argument("--budgets", type=int, nargs="+", default=[32, 64, 128],
                    help="uniform spp to compare with")
    ap.add_argument("--plan-budgets", type=float, nargs="+",
                    default=[10, 12, 16, 20, 24, 32, 40, 48, 64, 96, 128],
                    help="budgets (mean spp) of the variance plan")
    ap.add_argument("--target", type=float, default=0.1, help="adaptive target error")
    ap.add_argument("--json", default="selective_benefit.json")
    args = ap.parse_args(argv)
    results = {"host": platform.node(), "estimator": ESTIMATOR, "scenes": []}
    for name in args.scenes:
        r = bench_scene(name, args.size, args.seeds, args.budgets, args.plan_budgets,
                        args.target, args.reference_spp, args.cache if str(args.cache) else None)
        results["scenes"].append(r)
        print_scene(r)
        sys.stdout.flush()
    Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
