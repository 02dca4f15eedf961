"""Error against run time: renders of each estimator at growing budgets, measured against a
reference.

`run_comparison` returns one row (a dict) per render:

    estimator, budget, budget_kind ('spp' or 'seconds'), spp, seed, relmse, mse, mare,
    kernel_seconds, wall_seconds, efficiency (= 1 / (relmse * wall_seconds)),
    kernel_efficiency (= 1 / (relmse * kernel_seconds)), nonfinite_samples,
    relmse_top_share (the share of relMSE in the worst 0.1 % of pixels), pass_size

Metric definitions are in manylights.analysis.metrics. Every render has its own seed
(seed, seed + 1, ... in estimator-then-budget order); a rendered reference takes the next
one, so it is independent of every render. One Renderer per estimator is built once and
reused across budgets, and warmed up by a one-sample pass before anything is timed, so that
no timing includes compilation.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import metrics
from .metrics import EPS

SEED_LIMIT = 2**32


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
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.loop import render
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


def assign_seeds(estimators, budgets, seed: int) -> dict[tuple[str, float], int]:
    """seed, seed + 1, ... for each (estimator, budget), estimators outermost."""
    out = {}
    i = 0
    for e in estimators:
        for b in budgets:
            out[(e, b)] = seed + i
            i += 1
    return out


def _timed_pass_size(renderer, min_budget: float, default: int) -> int:
    """Samples per pass for a time budget: about a twentieth of the smallest budget per
    pass (so a render overshoots its budget by little), from a timed one-sample pass
    (after an untimed one: the first launch may finish compiling)."""
    renderer.run_pass(0, 0, 1)
    t0 = time.perf_counter()
    renderer.run_pass(0, 0, 1)
    t1 = max(time.perf_counter() - t0, 1e-6)
    return int(max(1, min(default, math.floor(min_budget / 20.0 / t1))))


TOP_FRACTION = 1e-3


def measure(image, ref: Reference, eps: float = EPS) -> dict:
    """relmse, mse, mare against the reference, and relmse_top_share: the share of relMSE
    that the worst 0.1 % of pixels hold (near 1: a few outliers decide the number, such as
    rare bright paths, or pixels where the reference missed them)."""
    e = metrics.relmse_map(image, ref.image, eps).ravel()
    k = max(1, math.ceil(TOP_FRACTION * e.size))
    total = float(e.sum())
    top = float(np.partition(e, e.size - k)[e.size - k:].sum()) if e.size else 0.0
    return {"relmse": metrics.relmse(image, ref.image, eps), "mse": metrics.mse(image, ref.image),
            "mare": metrics.mare(image, ref.image, eps),
            "relmse_top_share": top / total if total > 0 else 0.0}


def run_comparison(scene, estimators, budgets, reference: Reference, *, options=None,
                   time_budget: bool = False, seed: int = 0, device: str | None = None,
                   pass_size: int | None = None, eps: float = EPS, images: dict | None = None,
                   on_row=None, renderers: dict | None = None) -> list[dict]:
    """Render every estimator at every budget and measure each image against `reference`.

    budgets: samples per pixel (ints), or with `time_budget` wall seconds: passes are
    rendered until the budget is spent (the last pass may overshoot it a little) and the
    samples done are counted. options: the RenderOptions shared by all estimators (its
    estimator field is replaced). images: if a dict, filled with {(estimator, budget):
    mean image}. on_row(row) is called after each render (progress). renderers: a dict to
    reuse or keep the Renderers in, by estimator."""
    from manylights.errors import ManylightsError
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.passes import Renderer
    from manylights.renderer.loop import render

    base = options or RenderOptions()
    budgets = sorted(set(budgets))
    if not budgets:
        raise ManylightsError("no budgets given")
    if time_budget:
        if not all(b > 0 for b in budgets):
            raise ManylightsError("time budgets must be positive seconds")
    elif not all(float(b).is_integer() and b >= 1 for b in budgets):
        raise ManylightsError("spp budgets must be whole numbers of at least 1")
    h, w = scene.sensor.height, scene.sensor.width
    if reference.image.shape != (h, w, 3):
        raise ManylightsError(f"the reference is {reference.image.shape[1]}x"
                              f"{reference.image.shape[0]} but the scene renders {w}x{h}")
    seeds = assign_seeds(estimators, budgets, seed)
    if max(seeds.values()) >= SEED_LIMIT or seed < 0:
        raise ManylightsError("seeds must fit in 32 bits")
    renderers = {} if renderers is None else renderers
    rows = []
    for name in estimators:
        opts = base.with_(estimator=name)
        r = renderers.get(name)
        if r is None:
            r = renderers[name] = Renderer(scene, opts, device)
        if time_budget:
            k = pass_size or _timed_pass_size(r, budgets[0], r.default_pass_size())
        else:
            r.run_pass(0, 0, 1)  # warm-up: the first launch may finish compiling
            k = pass_size
        for b in budgets:
            s = seeds[(name, b)]
            if time_budget:
                t_start = time.perf_counter()

                def stop(t_start=t_start, b=b):
                    return time.perf_counter() - t_start >= b
                res = render(scene, opts, spp=SEED_LIMIT - 1, seed=s, pass_size=k, renderer=r,
                             should_stop=stop)
            else:
                res = render(scene, opts, spp=int(b), seed=s, pass_size=k, renderer=r)
            m = res.metadata
            row = {"estimator": name, "budget": float(b) if time_budget else int(b),
                   "budget_kind": "seconds" if time_budget else "spp", "spp": int(m["spp"]),
                   "seed": s, **measure(res.mean, reference, eps),
                   "kernel_seconds": float(m["kernel_seconds"]),
                   "wall_seconds": float(m["wall_seconds"]),
                   "pass_size": int(m["pass_size"]),
                   "nonfinite_samples": int(m["nonfinite_samples"])}
            row["efficiency"] = metrics.efficiency(row["relmse"], row["wall_seconds"])
            row["kernel_efficiency"] = metrics.efficiency(row["relmse"], row["kernel_seconds"])
            rows.append(row)
            if images is not None:
                images[(name, row["budget"])] = res.mean
            if on_row is not None:
                on_row(row)
    return rows


def summarise(rows: list[dict], target: float) -> list[dict]:
    """Per estimator: time to `target` relMSE on wall and on kernel seconds (see
    metrics.time_to_target_detail), the relMSE and efficiency at the largest budget, the
    best efficiency, samples per second. Ranked: estimators reaching the target first by
    that time, then the others by their relMSE at the largest budget."""
    out = []
    for name in dict.fromkeys(r["estimator"] for r in rows):
        rs = sorted((r for r in rows if r["estimator"] == name), key=lambda r: r["budget"])
        wall = metrics.time_to_target_detail([r["wall_seconds"] for r in rs],
                                             [r["relmse"] for r in rs], target)
        kern = metrics.time_to_target_detail([r["kernel_seconds"] for r in rs],
                                             [r["relmse"] for r in rs], target)
        last = rs[-1]
        effs = [r["efficiency"] for r in rs if r["efficiency"] is not None]
        spp_total = sum(r["spp"] for r in rs)
        wall_total = sum(r["wall_seconds"] for r in rs)
        out.append({"estimator": name, "target": target,
                    "time_to_target": wall.seconds, "time_to_target_how": wall.how,
                    "kernel_time_to_target": kern.seconds, "kernel_time_to_target_how": kern.how,
                    "final_budget": last["budget"], "final_spp": last["spp"],
                    "final_relmse": last["relmse"], "final_efficiency": last["efficiency"],
                    "best_efficiency": max(effs) if effs else None,
                    "spp_per_second": spp_total / wall_total if wall_total > 0 else None})
    reached = sorted((s for s in out if s["time_to_target"] is not None),
                     key=lambda s: s["time_to_target"])
    rest = sorted((s for s in out if s["time_to_target"] is None),
                  key=lambda s: s["final_relmse"])
    ranked = reached + rest
    for i, s in enumerate(ranked, 1):
        s["rank"] = i
    return ranked


def equal_time_rows(rows: list[dict]) -> tuple[float, dict[str, dict]]:
    """For side-by-side crops at (closest to) equal time: T = the longest wall time every
    estimator reached (the smallest of their largest times), and each estimator's render
    whose wall time is closest to T on a log scale."""
    names = list(dict.fromkeys(r["estimator"] for r in rows))
    t = min(max(r["wall_seconds"] for r in rows if r["estimator"] == n) for n in names)
    lt = math.log(max(t, 1e-9))
    pick = {}
    for n in names:
        rs = [r for r in rows if r["estimator"] == n]
        pick[n] = min(rs, key=lambda r: abs(math.log(max(r["wall_seconds"], 1e-9)) - lt))
    return t, pick


def crop_window(images, ref, size: int, eps: float = EPS) -> tuple[int, int, int, int]:
    """(x, y, w, h) of the size x size window where the given images' relative squared
    error against `ref`, summed, is largest (the most telling region), searched on a grid
    of steps of size/4."""
    h, w = ref.shape[:2]
    size = max(1, min(size, h, w))
    err = sum(metrics.relmse_map(im, ref, eps) for im in images)
    c = np.zeros((h + 1, w + 1))
    c[1:, 1:] = np.cumsum(np.cumsum(err, axis=0), axis=1)
    step = max(1, size // 4)
    best, best_xy = -1.0, (0, 0)
    for y in list(range(0, h - size + 1, step)) + [h - size]:
        for x in list(range(0, w - size + 1, step)) + [w - size]:
            s = c[y + size, x + size] - c[y, x + size] - c[y + size, x] + c[y, x]
            if s > best:
                best, best_xy = s, (x, y)
    return best_xy[0], best_xy[1], size, size
