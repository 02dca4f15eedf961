"""The tables of a comparison, as data: per (variant, budget) the mean over runs with 95 %
intervals (`points`), per variant the time to a target relMSE with its interval, the fitted
convergence slope and the set-up seconds (`summarise`), and the renders at (closest to)
equal time (`equal_time`, `crop_window`).

Intervals (analysis.intervals.mean_interval): Student-t across the R independent runs of a
budget, relMSE's cut at 0. Time to target: on the curve of mean relMSE against mean
seconds per budget (metrics.time_to_target_detail, never extrapolated); its interval is
where the band's edges reach the target: the lower edge (relMSE_lo) gives the earliest
time, the upper edge (relMSE_hi) the latest. It is as wide as the band is tall where the
curve crosses the target, and takes the band's pointwise 95 % coverage, not a joint one.
Slope: least squares of log relMSE against log seconds over the budgets, fitted to each
run's curve apart (R independent slopes), reported as their mean and its t interval."""

from __future__ import annotations

import math

import numpy as np

from . import metrics
from .intervals import loglog_slope, mean_interval
from .metrics import EPS


def _labels(rows) -> list[str]:
    return list(dict.fromkeys(r["estimator"] for r in rows))


def points(rows: list[dict]) -> list[dict]:
    """One dict per (variant, budget), variants in order, budgets ascending: runs, mean spp,
    relmse (+ _lo, _hi, _sd), flip (+ _lo, _hi, _sd; None when not measured), mse, mare,
    wall_seconds and kernel_seconds (mean, + _sd), efficiency = 1 / (mean relMSE x mean
    wall seconds), kernel_efficiency, the largest relmse_top_share of its runs."""
    out = []
    for label in _labels(rows):
        mine = [r for r in rows if r["estimator"] == label]
        for b in sorted({r["budget"] for r in mine}):
            rs = [r for r in mine if r["budget"] == b]
            p = {"estimator": label, "budget": b, "budget_kind": rs[0]["budget_kind"],
                 "runs": len(rs), "spp": float(np.mean([r["spp"] for r in rs])),
                 "spp_min": min(r["spp"] for r in rs), "spp_max": max(r["spp"] for r in rs)}
            p.update(mean_interval([r["relmse"] for r in rs], lower=0.0).as_dict("relmse"))
            flips = [r.get("flip") for r in rs]
            if all(f is not None for f in flips):
                p.update(mean_interval(flips, lower=0.0).as_dict("flip"))
            else:
                p.update({"flip": None, "flip_lo": None, "flip_hi": None, "flip_sd": None})
            for k in ("mse", "mare"):
                p[k] = float(np.mean([r[k] for r in rs]))
            for k in ("wall_seconds", "kernel_seconds"):
                iv = mean_interval([r[k] for r in rs])
                p[k], p[k + "_sd"] = iv.mean, iv.sd
            p["efficiency"] = metrics.efficiency(p["relmse"], p["wall_seconds"])
            p["kernel_efficiency"] = metrics.efficiency(p["relmse"], p["kernel_seconds"])
            p["relmse_top_share"] = max(r.get("relmse_top_share", 0.0) for r in rs)
            out.append(p)
    return out


def _time_bound(times, errors, target: float, earliest: bool) -> metrics.TimeToTarget:
    """time_to_target_detail on a band's edge. An edge cut at 0 (earliest side) has no
    logarithm: where it first reaches the target at such a point, the earliest time is the
    segment's start, not its end."""
    got = metrics.time_to_target_detail(times, errors, target)
    if earliest and got.how == "interpolated":
        pts = sorted(zip(times, errors))
        i = next(j for j, (t, e) in enumerate(pts) if e <= target)
        if pts[i][1] <= 0:
            return metrics.TimeToTarget(pts[i - 1][0], "interpolated")
    return got


def _ttt(ps: list[dict], time_key: str, target: float, prefix: str) -> dict:
    t = [p[time_key] for p in ps]
    mid = metrics.time_to_target_detail(t, [p["relmse"] for p in ps], target)
    out = {prefix: mid.seconds, prefix + "_how": mid.how, prefix + "_lo": None,
           prefix + "_lo_how": None, prefix + "_hi": None, prefix + "_hi_how": None}
    if all(p["relmse_lo"] is not None for p in ps):
        lo = _time_bound(t, [p["relmse_lo"] for p in ps], target, earliest=True)
        hi = _time_bound(t, [p["relmse_hi"] for p in ps], target, earliest=False)
        out.update({prefix + "_lo": lo.seconds, prefix + "_lo_how": lo.how,
                    prefix + "_hi": hi.seconds, prefix + "_hi_how": hi.how})
    return out


def _slopes(rows: list[dict], time_key: str, prefix: str) -> dict:
    slopes = []
    for run in sorted({r["run"] for r in rows}):
        rs = sorted((r for r in rows if r["run"] == run), key=lambda r: r["budget"])
        s = loglog_slope([r[time_key] for r in rs], [r["relmse"] for r in rs])
        if s is not None:
            slopes.append(s)
    if not slopes:
        return {prefix: None, prefix + "_lo": None, prefix + "_hi": None}
    iv = mean_interval(slopes)
    return {prefix: iv.mean, prefix + "_lo": iv.lo, prefix + "_hi": iv.hi}


def summarise(rows: list[dict], target: float, setup: dict | None = None) -> list[dict]:
    """Per variant: time to `target` relMSE on wall and on kernel seconds with intervals,
    the convergence slope on both, relMSE, FLIP and efficiency at the largest budget, the
    best efficiency, samples per second, and its set-up seconds (from `setup`, as
    Comparison.setup holds them). Ranked: variants reaching the target first by that time,
    then the others by their relMSE at the largest budget."""
    if not target > 0:
        raise ValueError(f"the target must be positive (got {target})")
    pts = points(rows)
    out = []
    for label in _labels(rows):
        ps = [p for p in pts if p["estimator"] == label]
        mine = [r for r in rows if r["estimator"] == label]
        last = ps[-1]
        effs = [p["efficiency"] for p in ps if p["efficiency"] is not None]
        wall_total = sum(r["wall_seconds"] for r in mine)
        s = {"estimator": label, "target": target, "runs": last["runs"],
             **_ttt(ps, "wall_seconds", target, "time_to_target"),
             **_ttt(ps, "kernel_seconds", target, "kernel_time_to_target"),
             **_slopes(mine, "wall_seconds", "slope"),
             **_slopes(mine, "kernel_seconds", "kernel_slope"),
             "final_budget": last["budget"], "final_spp": last["spp"],
             "final_relmse": last["relmse"], "final_relmse_lo": last["relmse_lo"],
             "final_relmse_hi": last["relmse_hi"], "final_flip": last["flip"],
             "final_flip_lo": last["flip_lo"], "final_flip_hi": last["flip_hi"],
             "final_wall_seconds": last["wall_seconds"],
             "final_efficiency": last["efficiency"],
             "best_efficiency": max(effs) if effs else None,
             "spp_per_second": (sum(r["spp"] for r in mine) / wall_total
                                if wall_total > 0 else None)}
        for k in ("setup_seconds", "compile_seconds", "warmup_seconds"):
            s[k] = (setup or {}).get(label, {}).get(k)
        out.append(s)
    reached = sorted((s for s in out if s["time_to_target"] is not None),
                     key=lambda s: s["time_to_target"])
    rest = sorted((s for s in out if s["time_to_target"] is None),
                  key=lambda s: s["final_relmse"])
    ranked = reached + rest
    for i, s in enumerate(ranked, 1):
        s["rank"] = i
    return ranked


def equal_time(pts: list[dict]) -> tuple[float, dict[str, dict]]:
    """For side-by-side images at (closest to) equal time: T = the longest mean wall time
    every variant reached (the smallest of their largest), and each variant's point whose
    mean wall time is closest to T on a log scale."""
    labels = list(dict.fromkeys(p["estimator"] for p in pts))
    t = min(max(p["wall_seconds"] for p in pts if p["estimator"] == n) for n in labels)
    lt = math.log(max(t, 1e-9))
    pick = {}
    for n in labels:
        ps = [p for p in pts if p["estimator"] == n]
        pick[n] = min(ps, key=lambda p: abs(math.log(max(p["wall_seconds"], 1e-9)) - lt))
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


def tables(comparison, target: float) -> dict:
    """A Comparison's tables as data: 'points' (per variant and budget), 'summary' (per
    variant, ranked), 'equal_time' ({'time': T, 'picks': {label: point}})."""
    pts = points(comparison.rows)
    t, pick = equal_time(pts)
    return {"points": pts, "summary": summarise(comparison.rows, target, comparison.setup),
            "equal_time": {"time": t, "picks": pick}}
