"""Error against run time: R independent renders of each estimator variant at each budget,
measured against a reference, with warm timings.

`run_comparison` returns a Comparison whose `rows` hold one dict per render:

    estimator (the variant's label, as written), base_estimator, budget, budget_kind ('spp' or
    'seconds'), run, spp, seed, relmse, mse, mare, flip, relmse_top_share, kernel_seconds,
    wall_seconds, efficiency (= 1 / (relmse * wall_seconds)), kernel_efficiency,
    nonfinite_samples, pass_size

and `setup` the seconds spent before any timed render, per variant: building its light
structures and program (setup_seconds, of which compile_seconds) and a warm-up render of
one sample per pixel through the same pass loop as the timed renders (warmup_seconds), so
that machine code generated at the first launch of a kernel is never inside a point.

Order: every Renderer is built and warmed first; then the renders take turns, run by run,
variant by variant, budget by budget, so that a drift in the machine's load touches every
curve alike rather than one budget or one estimator. Seeds do not depend on that order:
seed, seed + 1, ... by variant, then budget, then run (`assign_seeds`); a rendered
reference takes the next one. Images are deterministic given (scene, options, seed, spp).

Metric definitions are in manylights.analysis.metrics and analysis.flip."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import metrics
from .metrics import EPS

SEED_LIMIT = 2**32
TOP_FRACTION = 1e-3
DEFAULT_RUNS = 4


@dataclass
class Reference:
    image: np.ndarray                 # (H, W, 3) float64
    variance: np.ndarray | None       # (H, W, 3) variance of the mean, where known
    description: str
    estimated_relmse: float | None    # mean(variance / (ref^2 + eps)), where known
    source: str                       # 'rendered' or 'file'
    path: str | None = None
    spp: int | None = None
    seed: int | None = None
    metadata: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"description": self.description, "estimated_relmse": self.estimated_relmse,
                "source": self.source, "path": self.path, "spp": self.spp, "seed": self.seed,
                "metadata": {k: (v if isinstance(v, (int, float, str)) else str(v))
                             for k, v in self.metadata.items()}}


def load_reference(path, width: int, height: int, eps: float = EPS) -> Reference:
    """A reference image from a file: any EXR with R, G, B channels of the scene's size (a
    manylights EXR's variance channels give its estimated relMSE; another renderer's has
    none, so its error is unknown)."""
    from .images import read_rgb_exr
    rgb, var, meta = read_rgb_exr(path, width, height)
    est = metrics.expected_relmse(var, rgb, eps) if var is not None else None
    if meta:
        desc = (f"{path} (manylights EXR: estimator {meta.get('manylights:estimator', '?')}, "
                f"{meta.get('manylights:spp', '?')} spp, seed {meta.get('manylights:seed', '?')})")
    else:
        desc = f"{path} (an external EXR; its own error is unknown)"
    spp = meta.get("manylights:spp")
    seed = meta.get("manylights:seed")
    return Reference(rgb, var, desc, est, "file", str(path),
                     int(spp) if spp is not None else None,
                     int(seed) if seed is not None else None, dict(meta))


def render_reference(scene, spp: int, seed: int, options=None, device: str | None = None,
                     pass_size: int | None = None, renderer=None, eps: float = EPS) -> Reference:
    """A reference rendered now with the `all` estimator (one shadow ray to every light),
    the other options as given."""
    from manylights.renderer.loop import render
    from manylights.renderer.options import RenderOptions
    opts = (options or RenderOptions()).with_(estimator="all")
    res = render(scene, opts, spp=spp, seed=seed, pass_size=pass_size, device=device,
                 renderer=renderer)
    est = metrics.expected_relmse(res.variance, res.mean, eps)
    m = res.metadata
    desc = (f"rendered: estimator all, {m['spp']} spp, seed {seed}, "
            f"{m['wall_seconds']:.2f} s")
    return Reference(res.mean, res.variance, desc, est, "rendered", None, m["spp"], seed,
                     {"wall_seconds": m["wall_seconds"], "kernel_seconds": m["kernel_seconds"],
                      "device": m["device"]})


def assign_seeds(labels, budgets, runs: int, seed: int) -> dict[tuple[str, float, int], int]:
    """seed, seed + 1, ... for each (variant label, budget, run): variants outermost, then
    budgets, then runs."""
    out = {}
    for label in labels:
        for b in budgets:
            for run in range(runs):
                out[(label, b, run)] = seed + len(out)
    return out


def measure(image, ref: Reference, eps: float = EPS, exposure: float = 0.0,
            flip: bool = True) -> dict:
    """relmse, mse, mare, flip (mean FLIP of the tone-mapped images; None with flip=False)
    against the reference, and relmse_top_share: the share of relMSE that the worst 0.1 %
    of pixels hold (near 1: a few outliers decide the number, such as rare bright paths, or
    pixels where the reference missed them)."""
    e = metrics.relmse_map(image, ref.image, eps).ravel()
    k = max(1, math.ceil(TOP_FRACTION * e.size))
    total = float(e.sum())
    top = float(np.partition(e, e.size - k)[e.size - k:].sum()) if e.size else 0.0
    out = {"relmse": metrics.relmse(image, ref.image, eps), "mse": metrics.mse(image, ref.image),
           "mare": metrics.mare(image, ref.image, eps), "flip": None,
           "relmse_top_share": top / total if total > 0 else 0.0}
    if flip:
        from .flip import flip_map
        out["flip"] = flip_map(image, ref.image, exposure)[1]
    return out


@dataclass
class Comparison:
    """What run_comparison measured: data only (writing files is analysis.compare_files')."""
    variants: list                    # [Variant]
    budgets: list
    budget_kind: str                  # 'spp' or 'seconds'
    runs: int
    seeds: dict                       # {(label, budget, run): seed}
    rows: list[dict]                  # one per render, in the order rendered
    setup: dict[str, dict]            # per label: setup_seconds, compile_seconds, warmup_...
    scene_setup_seconds: float        # BVH build and upload, once for all variants
    device: str
    images: dict = field(default_factory=dict, repr=False)  # {(label, budget): (mean, var)}, run 0
    # {(label, budget): (runs, sum of means, sum of squared means)}, float64, for the
    # across-runs variance of a pixel mean at every budget (`across_runs_variance`).
    sums: dict = field(default_factory=dict, repr=False)

    @property
    def labels(self) -> list[str]:
        return [v.label for v in self.variants]

    def across_runs_variance(self, label: str, budget) -> np.ndarray | None:
        """The sample variance (ddof = 1) over the runs of the pixel means (H, W, 3) of
        `label` at `budget`: the variance of one render's mean, measured; None with one run.
        Unlike a render's own estimate it needs no second sample per pixel."""
        n, s, sq = self.sums[(label, budget)]
        if n < 2:
            return None
        return np.maximum(sq - s * s / n, 0.0) / (n - 1)


def _check_budgets(budgets, time_budget: bool) -> list:
    from manylights.errors import ManylightsError
    budgets = sorted(set(budgets))
    if not budgets:
        raise ManylightsError("no budgets given")
    if time_budget:
        if not all(b > 0 and math.isfinite(b) for b in budgets):
            raise ManylightsError("time budgets must be positive seconds")
        return [float(b) for b in budgets]
    if not all(float(b).is_integer() and b >= 1 for b in budgets):
        raise ManylightsError("spp budgets must be whole numbers of at least 1")
    return [int(b) for b in budgets]


def _warm_up(scene, renderer, options, seed: int, pass_size, time_budget: bool,
             min_budget: float) -> tuple[dict, int | None]:
    """One 1-spp render through the same loop as the timed ones (it launches the same kernel
    at the same local size, so the first launch's code generation happens here), and for
    time budgets a second, warm one that sizes the passes: about a twentieth of the smallest
    budget each, so that a render overshoots its budget by little. The images are dropped."""
    from manylights.renderer.loop import render
    t0 = time.perf_counter()
    res = render(scene, options, spp=1, seed=seed, pass_size=1, renderer=renderer)
    info = {"warmup_seconds": time.perf_counter() - t0,
            "warmup_kernel_seconds": float(res.metadata["kernel_seconds"])}
    k = pass_size
    if time_budget and k is None:
        t1 = time.perf_counter()
        render(scene, options, spp=1, seed=seed, pass_size=1, renderer=renderer)
        dt = max(time.perf_counter() - t1, 1e-6)
        k = int(max(1, min(renderer.default_pass_size(), math.floor(min_budget / 20.0 / dt))))
        info["warmup_seconds"] += time.perf_counter() - t1
    return info, k


def run_comparison(scene, variants, budgets, reference: Reference, *, runs: int = DEFAULT_RUNS,
                   options=None, time_budget: bool = False, seed: int = 0,
                   device: str | None = None, pass_size: int | None = None, eps: float = EPS,
                   exposure: float = 0.0, flip: bool = True, on_row=None,
                   device_scene=None) -> Comparison:
    """Render every variant `runs` times at every budget and measure each image against
    `reference`.

    variants: Variant objects or texts such as 'ris:candidates=4' (parsed on top of
    `options`, the RenderOptions every variant shares). budgets: samples per pixel (whole
    numbers), or with `time_budget` wall seconds: passes are rendered until the budget is
    spent (the last pass may overshoot it a little) and the samples done are counted.
    on_row(row) is called after each render (progress). device_scene: a DeviceScene of
    `scene` to reuse (its BVH and light structures)."""
    from manylights.errors import ManylightsError
    from manylights.renderer.loop import render
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.passes import DeviceScene

    from .variants import Variant, parse_variant

    base = options or RenderOptions()
    variants = [v if isinstance(v, Variant) else parse_variant(v, base) for v in variants]
    labels = list(dict.fromkeys(v.label for v in variants))
    if len(labels) != len(variants):
        raise ManylightsError("every variant needs its own label")
    if not variants:
        raise ManylightsError("no estimators given")
    budgets = _check_budgets(budgets, time_budget)
    if not (isinstance(runs, int) and 1 <= runs <= 1000):
        raise ManylightsError(f"runs must be a whole number in 1..1000 (got {runs})")
    h, w = scene.sensor.height, scene.sensor.width
    if reference.image.shape != (h, w, 3):
        raise ManylightsError(f"the reference is {reference.image.shape[1]}x"
                              f"{reference.image.shape[0]} but the scene renders {w}x{h}")
    seeds = assign_seeds(labels, budgets, runs, seed)
    if seed < 0 or max(seeds.values()) >= SEED_LIMIT:
        raise ManylightsError("seeds must fit in 32 bits")

    t0 = time.perf_counter()
    ds = device_scene if device_scene is not None else DeviceScene(scene, device)
    scene_setup = time.perf_counter() - t0 if device_scene is None else 0.0
    renderers, setup, passes = {}, {}, {}
    for v in variants:
        t0 = time.perf_counter()
        r = ds.renderer(v.options)
        shared = next((lbl for lbl, other in renderers.items() if other is r), None)
        renderers[v.label] = r
        info = {"setup_seconds": time.perf_counter() - t0,
                "compile_seconds": float(r.compile_seconds), "shares_program_of": shared}
        if shared is None:
            warm, k = _warm_up(scene, r, v.options, seed, pass_size, time_budget, budgets[0])
        else:
            warm, k = {"warmup_seconds": 0.0, "warmup_kernel_seconds": 0.0}, passes[shared]
            info["compile_seconds"] = 0.0
        info.update(warm)
        info["pass_size"] = k
        setup[v.label], passes[v.label] = info, k

    rows, images, sums = [], {}, {}
    for run in range(runs):
        for v in variants:
            r, k = renderers[v.label], passes[v.label]
            for b in budgets:
                s = seeds[(v.label, b, run)]
                if time_budget:
                    t_start = time.perf_counter()

                    def stop(t_start=t_start, b=b):
                        return time.perf_counter() - t_start >= b
                    res = render(scene, v.options, spp=SEED_LIMIT - 1, seed=s, pass_size=k,
                                 renderer=r, should_stop=stop)
                else:
                    res = render(scene, v.options, spp=int(b), seed=s, pass_size=k, renderer=r)
                m = res.metadata
                row = {"estimator": v.label, "base_estimator": v.estimator, "budget": b,
                       "budget_kind": "seconds" if time_budget else "spp", "run": run,
                       "spp": int(m["spp"]), "seed": s,
                       **measure(res.mean, reference, eps, exposure, flip),
                       "kernel_seconds": float(m["kernel_seconds"]),
                       "wall_seconds": float(m["wall_seconds"]),
                       "pass_size": int(m["pass_size"]),
                       "nonfinite_samples": int(m["nonfinite_samples"])}
                row["efficiency"] = metrics.efficiency(row["relmse"], row["wall_seconds"])
                row["kernel_efficiency"] = metrics.efficiency(row["relmse"],
                                                              row["kernel_seconds"])
                rows.append(row)
                if run == 0:
                    images[(v.label, b)] = (res.mean, res.variance)
                    sums[(v.label, b)] = (1, res.mean.copy(), res.mean * res.mean)
                else:
                    n, acc, acc_sq = sums[(v.label, b)]
                    acc += res.mean
                    acc_sq += res.mean * res.mean
                    sums[(v.label, b)] = (n + 1, acc, acc_sq)
                if on_row is not None:
                    on_row(row)
    return Comparison(variants, budgets, "seconds" if time_budget else "spp", runs, seeds,
                      rows, setup, scene_setup, str(ds.device_info), images, sums)
