"""What selective rendering buys: the variance plan of scenes/plans/variance.toml, with a
budget in seconds, against the best single estimator chosen in hindsight.

For each scene, at its own image size:
- a reference: a long render of `tree` (another seed; its expected relMSE, from its own
  variance, is taken off every relMSE below: it adds to all of them alike), whose per-pixel
  variances are also the truth for the Neyman bound;
- every candidate of the plan rendered uniformly at SCREEN_SPP (one seed): the KEEP most
  efficient by relMSE x seconds, power (the plan's default) and tree go on;
- those uniformly at each budget (32 and 64 spp by default), over several seeds: the best
  single estimator at a budget is the one of lowest relMSE x seconds there;
- the variance plan with budget_seconds at fractions of the best single's time at each
  budget: the time it takes to reach the best single's relMSE is read off its
  (seconds, relMSE) curve, linearly in log-log between measured points, never extrapolated
  (manylights.analysis.metrics.time_to_target_detail; "first-point": its cheapest run
  already does better, an upper bound). Its seconds are render seconds: trial, pilot and
  every host step included, start-up (program builds, done once per process) apart, as
  the uniform renders' are (their programs are built before they are timed);
- how close each run kept its budget, and how often two seeds chose a different estimator
  for a region (beside the records' own bootstrap estimate);
- the plan with one estimator (tree) at the uniform tree render's time: its allocation's
  gain in relMSE x time, from the reference's per-pixel variances and the plan's counts,
  beside the Neyman bound (samples in proportion to sigma / sqrt(c), c taken equal: one
  estimator), and measured (uniform's relMSE x seconds over the plan's, overheads in).

Seeds are the outermost loop, so that other work on a shared machine falls on every
configuration alike; seconds are the fastest of the seeds, relMSE their mean.

    python benchmarks/selective_benefit.py [--scenes cornell-36 many-1000 rooms-1k]
        [--seeds 3] [--budgets 32 64] [--reference-spp 512] [--json OUT.json] [--extras]

References are kept in --cache (a temporary folder by default). --extras adds the
foveated plan and adaptive sampling against uniform renders of the same samples.

Scenes: cornell-36 (36 lights over two decades), cornell-1000 (its geometry with a 40 x 25
grid of 1,000 small lights over four decades, built here through the API), many-1000
(scenes/many-1000.xml) and rooms-1k (scenes/rooms-1k.xml: 4 x 4 rooms, 1,024 lights).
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

from manylights.analysis.metrics import expected_relmse, relmse, time_to_target_detail
from manylights.renderer.loop import render
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.scene.mitsuba_xml import load_scene
from manylights.scene.model import LIGHT_PARALLELOGRAM, Lights, Scene
from manylights.selective.allocation import allocation_gain, neyman_bound, option_label
from manylights.selective.jobs import warm_up
from manylights.selective.maps import relative_variance
from manylights.selective.plan import Plan
from manylights.selective.plan_file import load_plan
from manylights.selective.render import render_adaptive, render_selective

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
    # `manylights generate --layout rooms`: 4 x 4 rooms joined by doorways, 8 x 8 ceiling
    # lights each, the camera looking through a doorway.
    "rooms-1k": lambda: load_scene(ROOT / "scenes" / "rooms-1k.xml"),
}
DEFAULT_SCENES = ["cornell-36", "many-1000", "rooms-1k"]


def set_size(scene: Scene, size: int | None) -> None:
    """`size` pixels wide, the scene's own aspect kept (None: the scene's own size)."""
    if size is None:
        return
    w, h = scene.sensor.width, scene.sensor.height
    scene.sensor.width, scene.sensor.height = size, max(1, round(size * h / w))


# The reference (and the one-estimator plan's estimator): tree, another seed.
REF_ESTIMATOR, REF_SPP, REF_SEED = "tree", 512, 1000
# Uniform renders of every candidate at this spp choose which go on to the budgets.
SCREEN_SPP = 4
KEEP = 2
# The variance plan's budget_seconds, as fractions of the best single estimator's time.
FRACTIONS = (0.3, 0.45, 0.6, 0.9)


def reference(name: str, scene: Scene, ds: DeviceScene, spp: int, cache: Path | None):
    """The reference render (mean, variance, per-pixel per-sample relative variance at spp
    and at spp / 2, seconds), from the cache when the same program made it."""
    from manylights.renderer.program import render_program_spec
    o = RenderOptions(REF_ESTIMATOR)
    key = render_program_spec(scene, o).cache_key()
    path = cache / f"{name}-{scene.sensor.width}x{scene.sensor.height}-{REF_ESTIMATOR}-" \
                   f"{spp}-{REF_SEED}-{key}.npz" if cache else None
    if path is not None and path.exists():
        z = np.load(path)
        return z["mean"], z["variance"], z["a"], z["a_half"], float(z["seconds"])
    r = ds.renderer(o)
    t0 = time.perf_counter()
    half = render(scene, spp=spp // 2, seed=REF_SEED, renderer=r)
    a_half = relative_variance(half.mean, half.variance) * (spp // 2)
    ref = render(scene, spp=spp, seed=REF_SEED, renderer=r,
                 accumulator=half.accumulator, start_sample=spp // 2)
    seconds = time.perf_counter() - t0
    a = relative_variance(ref.mean, ref.variance) * spp
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, mean=ref.mean, variance=ref.variance, a=a, a_half=a_half,
                 seconds=seconds)
    return ref.mean, ref.variance, a, a_half, seconds


class Bench:
    def __init__(self, scene: Scene, ds: DeviceScene, ref: np.ndarray, ref_relmse: float):
        self.scene, self.ds, self.ref, self.ref_relmse = scene, ds, ref, ref_relmse
        self.pixels = scene.sensor.width * scene.sensor.height

    def relmse(self, image) -> float:
        """relMSE against the reference, its own expected relMSE taken off."""
        return relmse(image, self.ref) - self.ref_relmse

    def renderer(self, o: RenderOptions) -> Renderer:
        r = self.ds.renderer(o)
        warm_up(r)
        return r

    def uniform(self, o: RenderOptions, spp: int, seed: int) -> dict:
        r = self.renderer(o)
        t0 = time.perf_counter()
        res = render(self.scene, spp=spp, seed=seed, renderer=r)
        seconds = time.perf_counter() - t0
        return {"relmse": self.relmse(res.mean), "seconds": seconds,
                "kernel_seconds": res.metadata["kernel_seconds"]}

    def plan(self, plan: Plan, seed: int) -> tuple[dict, object]:
        res = render_selective(self.scene, plan, seed=seed, device_scene=self.ds)
        m = res.metadata
        t = m["time"]
        labels = [option_label(RenderOptions(**{k: r[k] for k in ("estimator", "candidates",
                                                                   "ris_source")
                                                if r.get(k) is not None}), RenderOptions())
                  for r in res.regions]
        return {"relmse": self.relmse(res.mean), "seconds": t["render_seconds"],
                "budget_seconds": t["budget_seconds"], "startup_seconds": t["startup_seconds"],
                "trial_seconds": m["pilot"]["trial_seconds"], "pilot": m["pilot"]["options"],
                "regions": labels,
                "flip_rates": [r.get("allocation", {}).get("flip_rate") for r in res.regions],
                "mean_spp": m["rendered_samples"] / self.pixels,
                "allocation": m.get("allocation")}, res


def candidates(vplan: Plan) -> list[RenderOptions]:
    default = vplan.default_options(RenderOptions())
    return vplan.map.candidate_options(default)


def mean_rows(runs: list[dict]) -> dict:
    """Seeds' runs of one configuration: relMSE their mean, seconds their fastest."""
    return {"relmse": statistics.fmean(r["relmse"] for r in runs),
            "relmse_per_seed": [r["relmse"] for r in runs],
            "seconds": min(r["seconds"] for r in runs),
            "median_seconds": statistics.median(r["seconds"] for r in runs)}


def disagreement(choices: list[list[str]]) -> float | None:
    """The share of (pair of seeds, region) whose estimators differ."""
    pairs = [(a, b) for i, a in enumerate(choices) for b in choices[i + 1:]]
    n = sum(len(a) for a, _ in pairs)
    return sum(x != y for a, b in pairs for x, y in zip(a, b)) / n if n else None


def bench_scene(name, size, seeds, budgets, ref_spp, cache, log):
    scene = SCENES[name]()
    set_size(scene, size)
    ds = DeviceScene(scene)
    w, h = scene.sensor.width, scene.sensor.height
    log(f"\n{name}: {len(scene.lights)} lights, {w}x{h}; reference {REF_ESTIMATOR} "
        f"{ref_spp} spp ...")
    ref, ref_var, a_truth, a_half, ref_seconds = reference(name, scene, ds, ref_spp, cache)
    ref_relmse = expected_relmse(ref_var, ref)
    b = Bench(scene, ds, ref, ref_relmse)
    out = {"scene": name, "lights": len(scene.lights), "width": w, "height": h,
           "device": str(ds.device_info),
           "reference": {"estimator": REF_ESTIMATOR, "spp": ref_spp, "seed": REF_SEED,
                         "seconds": ref_seconds, "expected_relmse": ref_relmse}}
    vplan = load_plan(PLANS / "variance.toml")
    cands = candidates(vplan)
    power, tree = RenderOptions(ESTIMATOR), RenderOptions(REF_ESTIMATOR)

    # Screening: every candidate, uniformly, at SCREEN_SPP.
    log("  screening the candidates ...")
    screen = []
    for o in cands:
        r = b.uniform(o, SCREEN_SPP, 1)
        screen.append({"estimator": option_label(o, RenderOptions()), **r,
                       "relmse_x_seconds": r["relmse"] * r["seconds"]})
    ranked = [cands[i] for i in np.argsort([x["relmse_x_seconds"] for x in screen])]
    keep = list(dict.fromkeys([*ranked[:KEEP], power, tree]))
    out["screen"] = screen

    # Uniform renders at each budget, seeds outermost.
    log(f"  uniform: {', '.join(option_label(o, RenderOptions()) for o in keep)} at "
        f"{budgets} spp x {seeds} seeds ...")
    runs = {(o, B): [] for o in keep for B in budgets}
    for seed in range(1, seeds + 1):
        for o in keep:
            for B in budgets:
                runs[(o, B)].append(b.uniform(o, B, seed))
    uniform = {(o, B): mean_rows(v) for (o, B), v in runs.items()}
    out["uniform"] = [{"estimator": option_label(o, RenderOptions()), "spp": B, **row}
                      for (o, B), row in uniform.items()]
    best = {B: min(keep, key=lambda o: uniform[(o, B)]["relmse"] * uniform[(o, B)]["seconds"])
            for B in budgets}

    # The variance plan with budget_seconds, at fractions of the best single's time.
    targets = sorted({round(f * uniform[(best[B], B)]["seconds"], 3) for B in budgets
                      for f in FRACTIONS})
    log(f"  variance plan: budget_seconds {targets} x {seeds} seeds ...")
    pruns = {T: [] for T in targets}
    for seed in range(1, seeds + 1):
        for T in targets:
            pruns[T].append(b.plan(replace(vplan, budget=None, budget_seconds=T,
                                           regions=dict(vplan.regions)), seed)[0])
    plan_rows = []
    for T, rs in pruns.items():
        row = {"budget_seconds": T, **mean_rows(rs),
               "time_error": max(abs(r["seconds"] / T - 1) for r in rs),
               "trial_seconds": statistics.fmean(r["trial_seconds"] for r in rs),
               "mean_spp": statistics.fmean(r["mean_spp"] for r in rs),
               "pilot": [r["pilot"] for r in rs], "regions": [r["regions"] for r in rs],
               "choice_disagreement": disagreement([r["regions"] for r in rs]),
               "pilot_disagreement": disagreement([[r["pilot"]] for r in rs]),
               "predicted_flip_rate": statistics.fmean(
                   f for r in rs for f in r["flip_rates"] if f is not None)}
        plan_rows.append(row)
    out["plan"] = plan_rows
    matches = []
    for B in budgets:
        for o in dict.fromkeys([best[B], power]):
            u = uniform[(o, B)]
            t = time_to_target_detail([r["seconds"] for r in plan_rows],
                                      [r["relmse"] for r in plan_rows], u["relmse"])
            matches.append({"against": option_label(o, RenderOptions()), "spp": B,
                            "best_single": o == best[B], "uniform_relmse": u["relmse"],
                            "uniform_seconds": u["seconds"], "plan_seconds": t.seconds,
                            "how": t.how,
                            "time_ratio": t.seconds / u["seconds"] if t.seconds else None})
    out["matches"] = matches

    # One estimator: the plan's allocation against the Neyman bound.
    def one(seconds):
        return replace(vplan, budget=None, budget_seconds=seconds,
                       map=replace(vplan.map, estimator=REF_ESTIMATOR, estimators=()),
                       regions={rid: replace(r, estimator=REF_ESTIMATOR)
                                for rid, r in vplan.regions.items()})
    bound, bound_half = neyman_bound(a_truth, 1.0), neyman_bound(a_half, 1.0)
    log(f"  one estimator ({REF_ESTIMATOR}) at the uniform render's time ...")
    ones = []
    for B in budgets:
        u = uniform[(tree, B)]
        rs, gains = [], []
        for seed in range(1, seeds + 1):
            row, res = b.plan(one(u["seconds"]), seed)
            rs.append(row)
            gains.append(allocation_gain(a_truth, 1.0, res.samples.ravel()))
        m = mean_rows(rs)
        measured = u["relmse"] * u["seconds"] / (m["relmse"] * statistics.fmean(
            r["seconds"] for r in rs))
        ones.append({"spp": B, "budget_seconds": u["seconds"], "relmse": m["relmse"],
                     "uniform_relmse": u["relmse"], "allocation_gain": statistics.fmean(gains),
                     "neyman_bound": bound, "neyman_bound_half_spp": bound_half,
                     "share_of_bound": statistics.fmean(gains) / bound,
                     "measured_gain": measured, "measured_share": measured / bound,
                     "record_share": statistics.fmean(r["allocation"]["share_of_bound"]
                                                      for r in rs),
                     "time_error": max(abs(r["seconds"] / r["budget_seconds"] - 1)
                                       for r in rs)})
    out["one_estimator"] = ones
    return out, b


def extras(b: Bench, seeds: int, log) -> dict:
    """The foveated plan and adaptive sampling, each against a uniform render of its mean
    samples per pixel (power)."""
    scene, power = b.scene, RenderOptions(ESTIMATOR)
    fplan = load_plan(PLANS / "foveated.toml")
    fovea = fplan.region_map(scene.sensor.width, scene.sensor.height) == 0
    log("  extras: foveated and adaptive ...")
    out = {}
    f = [render_selective(scene, fplan, seed=k, device_scene=b.ds) for k in range(1, seeds + 1)]
    spp = max(1, round(statistics.fmean(r.metadata["samples"] for r in f) / b.pixels))
    u = [render(scene, spp=spp, seed=k, renderer=b.renderer(power)) for k in range(1, seeds + 1)]
    out["foveated"] = {"spp": spp,
                       "plan_fovea_relmse": statistics.fmean(relmse(r.mean[fovea], b.ref[fovea])
                                                             for r in f),
                       "uniform_fovea_relmse": statistics.fmean(
                           relmse(r.mean[fovea], b.ref[fovea]) for r in u)}
    a = [render_adaptive(scene, 0.1, power, seed=k, pilot_spp=8, max_spp=256,
                         device_scene=b.ds) for k in range(1, seeds + 1)]
    spp = max(1, round(statistics.fmean(r.metadata["samples"] for r in a) / b.pixels))
    u = [render(scene, spp=spp, seed=k, renderer=b.renderer(power)) for k in range(1, seeds + 1)]
    out["adaptive"] = {"target": 0.1, "spp": spp,
                       "relmse": statistics.fmean(b.relmse(r.mean) for r in a),
                       "uniform_relmse": statistics.fmean(b.relmse(r.mean) for r in u)}
    return out


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def print_scene(r):
    print(f"\n## {r['scene']} ({r['lights']} lights, {r['width']}x{r['height']}; reference "
          f"{r['reference']['estimator']} {r['reference']['spp']} spp, its expected relMSE "
          f"{r['reference']['expected_relmse']:.2e} taken off)")
    print("uniform:  " + "  ".join(f"{u['estimator']} {u['spp']} spp {u['relmse']:.5f} "
                                   f"{u['seconds']:.2f} s" for u in r["uniform"]))
    for p in r["plan"]:
        print(f"plan budget {p['budget_seconds']:.2f} s: {p['seconds']:.2f} s (off by at most "
              f"{p['time_error']:.1%}), relMSE {p['relmse']:.5f}, {p['mean_spp']:.1f} spp "
              f"mean, trial {p['trial_seconds']:.3f} s, pilots {p['pilot']}, regions differ "
              f"between seeds {fmt(p['choice_disagreement'], '.0%')} (records' estimate "
              f"{p['predicted_flip_rate']:.0%})")
    for m in r["matches"]:
        tag = " [best single]" if m["best_single"] else ""
        print(f"plan vs {m['against']} {m['spp']} spp{tag} (relMSE {m['uniform_relmse']:.5f}, "
              f"{m['uniform_seconds']:.2f} s): reached in {fmt(m['plan_seconds'], '.2f')} s "
              f"({m['how']}) = {fmt(m['time_ratio'], '.2f')} x its time")
    for o in r["one_estimator"]:
        print(f"one estimator ({REF_ESTIMATOR}) at {o['budget_seconds']:.2f} s ({o['spp']} spp "
              f"uniform): gain {o['allocation_gain']:.2f} of a Neyman bound of "
              f"{o['neyman_bound']:.2f} ({o['share_of_bound']:.0%}; the bound at half the "
              f"reference's spp {o['neyman_bound_half_spp']:.2f}); measured with overheads "
              f"{o['measured_gain']:.2f} ({o['measured_share']:.0%}); the record's own "
              f"estimate {o['record_share']:.0%}; time off by at most {o['time_error']:.1%}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=DEFAULT_SCENES, choices=list(SCENES))
    ap.add_argument("--size", type=int, default=None,
                    help="image width in pixels (default: each scene's own size)")
    ap.add_argument("--seeds", type=int, default=3, help="renders per configuration")
    ap.add_argument("--reference-spp", type=int, default=REF_SPP)
    ap.add_argument("--cache", type=Path,
                    default=Path(tempfile.gettempdir()) / "manylights-selective-benefit",
                    help="folder for reference renders ('' for none)")
    ap.add_argument("--budgets", type=int, nargs="+", default=[32, 64],
                    help="uniform spp to compare with")
    ap.add_argument("--extras", action="store_true",
                    help="also the foveated plan and adaptive sampling")
    ap.add_argument("--json", default="selective_benefit.json")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t0:6.0f} s] {msg}", file=sys.stderr, flush=True)
    results = {"host": platform.node(), "estimator": ESTIMATOR, "argv": sys.argv[1:],
               "scenes": []}
    for name in args.scenes:
        r, b = bench_scene(name, args.size, args.seeds, args.budgets, args.reference_spp,
                           args.cache if str(args.cache) else None, log)
        if args.extras:
            r["extras"] = extras(b, args.seeds, log)
        results["scenes"].append(r)
        print_scene(r)
        sys.stdout.flush()
    results["seconds"] = time.perf_counter() - t0
    Path(args.json).write_text(json.dumps(results, indent=2, default=str) + "\n")
    print(f"\nwrote {args.json} ({results['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
