"""How a variance-driven plan spends its budget: which estimator each region uses and how
many samples per pixel each region gets, from the statistics of an estimator trial and a
pilot render. Pure numpy: manylights.selective.render renders, this module decides.

Whole-image relMSE is the mean over pixels of a_i / n_i, a_i a pixel's per-sample relative
variance (variance of one sample / (mean^2 + 1e-2)) and n_i its samples; a sample of pixel i
costs c_i seconds. For a time T = sum n_i c_i the minimum is at n_i proportional to
sqrt(a_i / c_i) (Lagrange), where relMSE x T = (mean sqrt(a_i c_i))^2: an estimator is worth
its relative variance times its cost, and a region's samples go as sqrt(a_j / c_j).

Also here: the order in which a region's pixels are launched (`tile_order`), since pixels
near each other in a pixel list share BVH nodes and cache lines on the device.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from manylights.renderer.options import RenderOptions

# A region's estimator is chosen from its own trial pixels only when it has this many;
# with fewer it takes the pilot's (a handful of 8-sample pixels cannot rank estimators).
MIN_TRIAL_PIXELS = 8
# Standard errors by which a candidate must beat the pilot's to replace it in a region.
SWITCH_Z = 2.0


def trial_pixels(width: int, height: int, stride: int) -> np.ndarray:
    """Pixel indices of a regular grid, one pixel in each stride x stride block (at the
    block's centre, inside the image), ascending."""
    off = min(stride // 2, width - 1), min(stride // 2, height - 1)
    xs = np.arange(off[0], width, stride)
    ys = np.arange(off[1], height, stride)
    return (ys[:, None] * width + xs[None, :]).ravel().astype(np.uint32)


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """The 16 low bits of v, each followed by a 0 bit (one axis of a Morton code)."""
    v = v.astype(np.uint64) & np.uint64(0xFFFF)
    for shift, mask in ((8, 0x00FF00FF), (4, 0x0F0F0F0F), (2, 0x33333333), (1, 0x55555555)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


@functools.lru_cache(maxsize=8)
def image_tile_order(width: int, height: int) -> np.ndarray:
    """Every pixel of a width x height image in tile order (computed once per size, so
    read-only: callers index it into new arrays)."""
    order = tile_order(np.arange(width * height, dtype=np.uint32), width)
    order.flags.writeable = False
    return order


def tile_order(pixels: np.ndarray, width: int) -> np.ndarray:
    """`pixels` (indices, y * width + x) sorted along the Morton (Z-order) curve, so that
    the 64 work-items of a work-group cover a compact patch of the image rather than a
    stretch of one row: their rays cross the same BVH nodes. Ties (none for images up to
    65536 pixels a side) keep their order."""
    pixels = np.asarray(pixels, np.uint32)
    x, y = pixels % np.uint32(width), pixels // np.uint32(width)
    code = _spread_bits(x) | (_spread_bits(y) << np.uint64(1))
    return np.ascontiguousarray(pixels[np.argsort(code, kind="stable")])


@dataclass
class Trial:
    """One candidate's trial: `spp` samples of each trial pixel."""
    options: RenderOptions
    label: str
    per_sample_relvar: np.ndarray     # (trial pixels,) a_i: relative variance of one sample
    seconds_per_sample: float         # device seconds per sample over the trial pixels

    def cost(self, where: np.ndarray | None = None) -> float:
        """Mean relative variance x seconds per sample over the trial pixels `where` (a
        boolean mask; None: all): the relMSE x time of a uniform allocation there, lower
        is better."""
        a = self.per_sample_relvar if where is None else self.per_sample_relvar[where]
        return float(a.mean()) * self.seconds_per_sample if a.size else math.inf


def option_label(options: RenderOptions, base: RenderOptions) -> str:
    """A short name for a candidate: its estimator, with the option keys that differ from
    `base` ("ris", "ris(candidates=4)")."""
    diff = [f"{k}={v}" for k, v in options.as_dict().items()
            if k != "estimator" and base.as_dict().get(k) != v]
    return options.estimator + (f"({', '.join(diff)})" if diff else "")


def choose_estimators(trials: list[Trial], trial_region: np.ndarray, region_ids,
                      fallback: int, keep: int | None = None,
                      discount: dict[int, float] | None = None
                      ) -> tuple[dict[int, int], dict[int, dict]]:
    """For each region id, the index into `trials` of the candidate with the lowest
    relative variance x cost on the region's trial pixels (`trial_region`: each trial
    pixel's region id), all compared on the same pixels; `fallback` where a region has
    fewer than MIN_TRIAL_PIXELS of them.

    Candidate `keep` (the pilot's, whose samples a region keeps) is the default: its score
    is multiplied by discount[rid] (<= 1), and another candidate replaces it only if the
    ratio of their scores is below 1 by SWITCH_Z standard errors (`_ratio_upper`, paired on
    the trial pixels): a few 8-sample pixels, with heavy-tailed variances, often rank two
    estimators the wrong way round, and a switch costs the pilot's samples.
    Also, per region, each candidate's score over the chosen one's (1: the chosen)."""
    choice, scores = {}, {}
    for rid in region_ids:
        where = trial_region == rid
        n = int(where.sum())
        if n < MIN_TRIAL_PIXELS:
            choice[rid] = fallback
            scores[rid] = {"trial_pixels": n, "chosen_by": "fallback (too few trial pixels)"}
            continue
        per_pixel = [t.per_sample_relvar[where] * t.seconds_per_sample for t in trials]
        if keep is not None and discount is not None:
            per_pixel[keep] = per_pixel[keep] * discount.get(rid, 1.0)
        cost = [float(p.mean()) for p in per_pixel]
        if keep is None:
            best = int(np.argmin(cost))
        else:
            def significant(i):
                return _ratio_upper(per_pixel[i], per_pixel[keep]) < 1.0
            better = [i for i in range(len(trials)) if i != keep and significant(i)]
            best = min(better, key=lambda i: cost[i]) if better else keep
        choice[rid] = best
        scores[rid] = {"trial_pixels": n, "chosen_by": "trial",
                       "relative_cost": {t.label: (c / cost[best] if cost[best] > 0 else 1.0)
                                         for t, c in zip(trials, cost)}}
    return choice, scores


def _ratio_upper(x: np.ndarray, y: np.ndarray) -> float:
    """mean(x) / mean(y) plus SWITCH_Z of its standard errors, for paired samples x_i, y_i
    (the delta method: var R ~ R^2 (var x / mx^2 + var y / my^2 - 2 cov / (mx my)) / n, so
    that x = 0.5 y on every pixel is certain, however spread the pixels are)."""
    n = len(x)
    mx, my = float(x.mean()), float(y.mean())
    if my <= 0:
        return math.inf
    r = mx / my
    if mx <= 0:
        return 0.0
    c = np.cov(x, y, ddof=1)
    rel = c[0, 0] / mx**2 + c[1, 1] / my**2 - 2 * c[0, 1] / (mx * my)
    return r + SWITCH_Z * r * math.sqrt(max(rel, 0.0) / n)


def allocate(size: dict[int, int], relvar: dict[int, float], cost: dict[int, float],
             floors: dict[int, int], reused: dict[int, int],
             samples_left: float) -> tuple[dict[int, int], bool]:
    """Samples per pixel of each region: n_j = max(floors_j, round(k sqrt(relvar_j /
    cost_j))), with k the largest for which the samples still to render,
    sum size_j (n_j - reused_j), fit in `samples_left`. relvar_j: the region's mean
    per-sample relative variance; cost_j: its seconds per sample (any unit common to all).
    Returns (spp, whether the floors alone fit)."""
    ids = list(size)
    root = np.array([math.sqrt(max(relvar[j], 0.0) / cost[j]) if cost[j] > 0 else 0.0
                     for j in ids])
    floor = np.array([floors[j] for j in ids], np.int64)
    sizes = np.array([size[j] for j in ids], np.int64)
    kept = np.array([reused[j] for j in ids], np.int64)

    def alloc(k):
        # round half to even, as Python's round()
        return np.maximum(floor, np.rint(k * root).astype(np.int64))

    def spent(n):
        return int((sizes * (n - kept)).sum())

    def as_dict(n):
        return {j: int(v) for j, v in zip(ids, n)}

    if not ids or spent(alloc(0.0)) > samples_left:
        return as_dict(alloc(0.0)), not ids
    if root.max() == 0.0:
        return as_dict(alloc(0.0)), True
    lo, hi = 0.0, 1.0
    while spent(alloc(hi)) <= samples_left and hi < 1e12:
        lo, hi = hi, hi * 2
    # Counts are integers: k to 1e-9 relative is well past the last one that can change.
    while hi - lo > 1e-9 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if spent(alloc(mid)) <= samples_left else (lo, mid)
    return as_dict(alloc(lo)), True


def allocate_levels(level: np.ndarray, relvar: np.ndarray, cost: np.ndarray,
                    counts: np.ndarray, samples_left: float) -> np.ndarray:
    """A refinement round's sample counts: pixels grouped by `level` (small ints), each
    pixel with its per-sample relative variance a_i, seconds per sample c_i and samples so
    far n_i. A level whose pixels share one count n minimises sum a_i / n + lambda n sum c_i
    at n proportional to sqrt(sum a_i / sum c_i); a pixel never loses samples, so pixel i
    gets max(n_i, round(k root_level)), with k the largest for which the new samples,
    sum of (target - n_i), fit in `samples_left`. Returns the targets (int64)."""
    level = np.asarray(level)
    counts = np.asarray(counts, np.int64)
    ids, inverse = np.unique(level, return_inverse=True)
    a = np.bincount(inverse, np.maximum(np.asarray(relvar, np.float64), 0.0), len(ids))
    c = np.bincount(inverse, np.asarray(cost, np.float64), len(ids))
    root_of = np.where(c > 0, np.sqrt(a / np.where(c > 0, c, 1.0)), 0.0)
    # The search runs over the distinct (level, count) pairs, weighted by their pixels.
    span = int(counts.max(initial=0)) + 1
    pairs, where, weight = np.unique(inverse.astype(np.int64) * span + counts,
                                     return_inverse=True, return_counts=True)
    root, have = root_of[pairs // span], pairs % span

    def targets(k):
        return np.maximum(have, np.rint(k * root).astype(np.int64))

    def spent(k):
        return int(((targets(k) - have) * weight).sum())

    if samples_left <= 0 or not counts.size or root_of.max() == 0.0:
        return counts.copy()
    lo, hi = 0.0, 1.0
    while spent(hi) <= samples_left and hi < 1e12:
        lo, hi = hi, hi * 2
    while hi - lo > 1e-9 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if spent(mid) <= samples_left else (lo, mid)
    return targets(lo)[where.ravel()]
