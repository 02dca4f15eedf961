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
# A candidate is compared only where it rendered at least this share of the trial pixels
# the best-covered one did: one whose share of the trial bought a few pixels only is too
# costly to win, and too poorly measured to rank (its few pixels may all be dark).
MIN_PIXEL_SHARE = 0.1
# Standard errors by which a candidate must beat the pilot's to replace it in a region.
SWITCH_Z = 2.0
# Candidates whose score is within this share of the lowest are taken as equally good: the
# first of them in the candidates' order is chosen (a steady choice).
TOLERANCE = 0.1
# The seed of trial_pixels' places within their blocks.
TRIAL_JITTER_KEY = 0x51A7E5


def trial_pixels(width: int, height: int, stride: int) -> np.ndarray:
    """Pixel indices of a stratified grid, ascending: one pixel in each stride x stride
    block whose centre is inside the image, at a place in the block's part inside the image
    drawn once per block (a fixed seed, TRIAL_JITTER_KEY). Not the block's centre: where a
    candidate's variance lies in a few pixels on a regular pattern (the edges of a grid of
    small lights), a fixed place in every block sees them too often or never, and the mean
    over the grid is no estimate of the image's (`all` on rooms-1k: 0.0029 on the centres,
    0.0081 over every pixel); over a random place in each block it is unbiased."""
    off = min(stride // 2, width - 1), min(stride // 2, height - 1)
    bx = np.arange(off[0], width, stride) // stride * stride    # the blocks' first columns
    by = np.arange(off[1], height, stride) // stride * stride
    rng = np.random.default_rng(TRIAL_JITTER_KEY)
    u = rng.random((2, by.size, bx.size))
    x = bx[None, :] + (u[0] * np.minimum(stride, width - bx)[None, :]).astype(np.int64)
    y = by[:, None] + (u[1] * np.minimum(stride, height - by)[:, None]).astype(np.int64)
    return np.sort((y * width + x).ravel()).astype(np.uint32)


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
    return np.ascontiguousarray(pixels[np.argsort(morton_code(pixels, width), kind="stable")])


def morton_code(pixels: np.ndarray, width: int) -> np.ndarray:
    """Each pixel's place along tile_order's curve (uint64)."""
    pixels = np.asarray(pixels, np.uint32)
    x, y = pixels % np.uint32(width), pixels // np.uint32(width)
    return _spread_bits(x) | (_spread_bits(y) << np.uint64(1))


@dataclass
class Trial:
    """One candidate's trial: `spp` samples of each of its trial pixels (a costly candidate
    renders only the first ones of the trial's list: NaN for the others)."""
    options: RenderOptions
    label: str
    per_sample_relvar: np.ndarray     # (trial pixels,) a_i: relative variance of one sample
    seconds_per_sample: float         # seconds per sample over its trial pixels
    # Relative spread of the seconds per sample between the trial's chunks (how much the
    # machine's other work moves it): the bootstrap of the choice draws from it.
    seconds_spread: float = 0.0

    def cost(self, where: np.ndarray | None = None) -> float:
        """Mean relative variance x seconds per sample over the trial pixels `where` (a
        boolean mask; None: all) that this candidate rendered: the relMSE x time of a
        uniform allocation there, lower is better."""
        a = self.per_sample_relvar if where is None else self.per_sample_relvar[where]
        a = a[np.isfinite(a)]
        return float(a.mean()) * self.seconds_per_sample if a.size else math.inf

    @property
    def pixels(self) -> int:
        """Trial pixels this candidate rendered."""
        return int(np.isfinite(self.per_sample_relvar).sum())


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
    """For each region id, the index into `trials` of its candidate, from each candidate's
    relative variance x cost on the region's trial pixels (`trial_region`: each trial
    pixel's region id), two candidates compared on the pixels both rendered; `fallback`
    where a region has fewer than MIN_TRIAL_PIXELS of them (a candidate with fewer, or
    with less than MIN_PIXEL_SHARE of the best-covered one's, is not compared there).

    A score is pessimistic: the mean raised by SWITCH_Z standard errors of it. The choice
    is steady rather than the lowest score: a few 4-sample pixels, with
    heavy-tailed variances, often rank two close candidates either way, so that two runs
    would pick differently. The region takes `keep` (the pilot's, whose samples it keeps;
    its score multiplied by discount[rid] <= 1) if its score is within TOLERANCE of the
    lowest or not above it by SWITCH_Z standard errors (paired on the trial pixels: a switch
    on a few noisy pixels would cost the pilot's samples), else the first candidate in the
    trials' order whose score is within TOLERANCE of the lowest. Also, per region, each
    candidate's score over the chosen one's (1: the chosen)."""
    choice, scores = {}, {}
    for rid in region_ids:
        where = trial_region == rid
        per_pixel = [t.per_sample_relvar[where] * t.seconds_per_sample for t in trials]
        if keep is not None and discount is not None:
            per_pixel[keep] = per_pixel[keep] * discount.get(rid, 1.0)
        best, cost, n = _steady_choice(per_pixel, keep)
        if best is None:
            choice[rid] = fallback
            scores[rid] = {"trial_pixels": n, "chosen_by": "fallback (too few trial pixels)"}
            continue
        choice[rid] = best
        scores[rid] = {"trial_pixels": n, "chosen_by": "trial",
                       "relative_cost": {t.label: (c / cost[best] if cost[best] > 0 else 1.0)
                                         for t, c in zip(trials, cost) if math.isfinite(c)}}
    return choice, scores


def _steady_choice(per_pixel: list[np.ndarray], keep: int | None
                   ) -> tuple[int | None, list[float], int]:
    """choose_estimators' rule on one region: (the chosen index or None, each candidate's
    score, the region's trial pixels). A candidate's score is its mean over the pixels it
    rendered, scaled to the reference's (the candidate that rendered most) by their ratio
    on the pixels both rendered, so that all are compared on the same pixels."""
    if not per_pixel:
        return None, [], 0
    x = np.stack([np.asarray(p, np.float64) for p in per_pixel])[:, None, :]
    choice, cost = _steady_choice_batch(x, keep)
    n = int(np.isfinite(x).sum(axis=2).max(initial=0))
    best = int(choice[0])
    return (None if best < 0 else best), [float(c) for c in cost[:, 0]], n


def _steady_choice_batch(x: np.ndarray, keep: int | None) -> tuple[np.ndarray, np.ndarray]:
    """_steady_choice for D draws at once: x is (candidates, D, pixels), NaN where a
    candidate did not render a pixel. Returns each draw's choice (-1: too few pixels) and
    the (candidates, D) scores (inf where not eligible)."""
    k_n, d_n, _ = x.shape
    ok = np.isfinite(x)
    v = np.where(ok, x, 0.0)
    count = ok.sum(axis=2)                                    # (K, D)
    eligible = (count >= MIN_TRIAL_PIXELS) & (count >= MIN_PIXEL_SHARE * count.max(axis=0))
    draws = np.arange(d_n)
    # The reference: the eligible candidate that rendered most (the first of equals).
    ref = np.argmax(np.where(eligible, count, -1), axis=0)    # (D,)
    v_ref, ok_ref = v[ref, draws], ok[ref, draws]             # (D, P)

    def paired_means(vk, okk, v2, ok2):
        both = okk & ok2
        nb = both.sum(axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            m1 = (vk * both).sum(axis=-1) / nb
            m2 = (v2 * both).sum(axis=-1) / nb
        return m1, m2, both, nb

    m_k, m_r, _, _ = paired_means(v, ok, v_ref[None], ok_ref[None])
    with np.errstate(invalid="ignore", divide="ignore"):
        ref_mean = (v_ref * ok_ref).sum(axis=1) / ok_ref.sum(axis=1)
        own_mean = (v * ok).sum(axis=2) / np.maximum(count, 1)
        cost = np.where(m_r > 0, m_k / m_r * ref_mean[None], own_mean)
    # Pessimistic: each score raised by SWITCH_Z relative standard errors of its own mean
    # (its pixels' spread): a few samples per pixel mostly miss the rare bright samples of a
    # poor candidate (uniform on many lights), whose mean then comes out low but whose
    # spread, from the pixels that did draw them, does not.
    with np.errstate(invalid="ignore", divide="ignore"):
        dev = np.where(ok, v - own_mean[..., None], 0.0)
        sd = np.sqrt((dev * dev).sum(axis=2) / np.maximum(count - 1, 1))
        rel_se = np.where(own_mean > 0, sd / (own_mean * np.sqrt(np.maximum(count, 1))), 0.0)
        cost = cost * (1.0 + SWITCH_Z * rel_se)
    cost = np.where(eligible, cost, np.inf)
    # Ties go to the first candidate: argmin returns the first minimum.
    best = np.argmin(cost, axis=0)                            # (D,)
    v_b, ok_b = v[best, draws], ok[best, draws]
    mx, my, both, nb = paired_means(v, ok, v_b[None], ok_b[None])
    dx = np.where(both, v - mx[..., None], 0.0)
    dy = np.where(both, v_b[None] - my[..., None], 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        vx = (dx * dx).sum(axis=2) / (nb - 1)
        vy = (dy * dy).sum(axis=2) / (nb - 1)
        cxy = (dx * dy).sum(axis=2) / (nb - 1)
        r = mx / my
        rel = vx / mx**2 + vy / my**2 - 2 * cxy / (mx * my)
        lower = r - SWITCH_Z * r * np.sqrt(np.maximum(rel, 0.0) / nb)
    # As _ratio_bounds: a zero mean is certain either way; fewer than two pixels, no bound.
    lower = np.where(my <= 0, np.where(mx > 0, np.inf, 0.0),
                     np.where((mx <= 0) | (nb < 2), 0.0, lower))
    near = eligible & (cost <= (1.0 + TOLERANCE) * cost[best, draws][None])
    first = np.argmax(near, axis=0)                           # the first near the lowest
    choice = first
    if keep is not None:
        keep_ok = near[keep] | (eligible[keep] & (lower[keep] <= 1.0))
        choice = np.where(keep_ok, keep, first)
        choice = np.where(eligible[keep], choice, -1)
    choice = np.where(eligible.any(axis=0), choice, -1)
    return choice, cost


def choice_flip_rate(trials: list[Trial], trial_region: np.ndarray, region_ids, fallback: int,
                     choice: dict[int, int], keep: int | None = None,
                     discount: dict[int, float] | None = None, draws: int = 32,
                     key: int = 0x5EED) -> dict[int, float]:
    """Per region, how often choose_estimators picks another candidate than `choice` when
    the trial is drawn again: the region's trial pixels resampled with replacement (the
    pixels' samples) and each candidate's seconds per sample scaled by a lognormal of its
    seconds_spread (the machine's other work). An estimate of how often a run with another
    seed would choose differently there; the draws use a fixed key, so a run's record is
    reproducible."""
    rng = np.random.default_rng(key)
    out = {}
    spread = np.array([t.seconds_spread for t in trials])
    for rid in region_ids:
        where = trial_region == rid
        n = int(where.sum())
        if n == 0 or not trials:
            out[rid] = 0.0
            continue
        per_pixel = np.stack([t.per_sample_relvar[where] * t.seconds_per_sample
                              for t in trials])
        if keep is not None and discount is not None:
            per_pixel[keep] *= discount.get(rid, 1.0)
        idx = rng.integers(0, n, (draws, n))
        scale = np.exp(rng.normal(0.0, 1.0, (len(trials), draws)) * spread[:, None])
        again, _ = _steady_choice_batch(per_pixel[:, idx] * scale[..., None], keep)
        again = np.where(again < 0, fallback, again)
        out[rid] = float((again != choice[rid]).mean())
    return out


def _ratio_bounds(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """mean(x) / mean(y) less and plus SWITCH_Z of its standard errors, for paired samples
    x_i, y_i (the delta method: var R ~ R^2 (var x / mx^2 + var y / my^2 - 2 cov / (mx my))
    / n, so that x = 0.5 y on every pixel is certain, however spread the pixels are)."""
    n = len(x)
    mx, my = float(x.mean()), float(y.mean())
    if my <= 0:
        return (math.inf, math.inf) if mx > 0 else (0.0, math.inf)
    r = mx / my
    if mx <= 0 or n < 2:
        return (0.0, 0.0) if mx <= 0 else (0.0, math.inf)
    dx, dy = x - mx, y - my
    # The sample (co)variances (ddof 1), written out: this runs for every bootstrap draw.
    vx, vy, cxy = (float(np.dot(u, v)) / (n - 1) for u, v in ((dx, dx), (dy, dy), (dx, dy)))
    rel = vx / mx**2 + vy / my**2 - 2 * cxy / (mx * my)
    half = SWITCH_Z * r * math.sqrt(max(rel, 0.0) / n)
    return r - half, r + half


def _ratio_upper(x: np.ndarray, y: np.ndarray) -> float:
    """The upper of _ratio_bounds."""
    return _ratio_bounds(x, y)[1]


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
                    counts: np.ndarray, samples_left: float,
                    spend: np.ndarray | None = None) -> np.ndarray:
    """A refinement round's sample counts: pixels grouped by `level` (small ints), each
    pixel with its per-sample relative variance a_i, seconds per sample c_i and samples so
    far n_i. A level whose pixels share one count n minimises sum a_i / n + lambda n sum c_i
    at n proportional to sqrt(sum a_i / sum c_i); a pixel never loses samples, so pixel i
    gets max(n_i, round(k root_level)), with k the largest for which the new samples,
    sum of (target - n_i), fit in `samples_left`. With `spend` (per pixel, what one sample
    costs: its seconds), sum of (target - n_i) spend_i fits in `samples_left` instead (a
    time budget). Returns the targets (int64)."""
    level = np.asarray(level)
    counts = np.asarray(counts, np.int64)
    ids, inverse = np.unique(level, return_inverse=True)
    inverse = inverse.ravel()
    a = np.bincount(inverse, np.maximum(np.asarray(relvar, np.float64), 0.0), len(ids))
    c = np.bincount(inverse, np.asarray(cost, np.float64), len(ids))
    root_of = np.where(c > 0, np.sqrt(a / np.where(c > 0, c, 1.0)), 0.0)
    # The search runs over the distinct (level, count) pairs, weighted by their pixels (or
    # by the sum of their pixels' spend).
    span = int(counts.max(initial=0)) + 1
    pairs, where, weight = np.unique(inverse.astype(np.int64) * span + counts,
                                     return_inverse=True, return_counts=True)
    where = where.ravel()
    if spend is not None:
        weight = np.bincount(where, np.asarray(spend, np.float64), len(pairs))
    root, have = root_of[pairs // span], pairs % span

    def targets(k):
        return np.maximum(have, np.rint(k * root).astype(np.int64))

    def spent(k):
        return ((targets(k) - have) * weight).sum()

    if samples_left <= 0 or not counts.size or root_of.max() == 0.0:
        return counts.copy()
    lo, hi = 0.0, 1.0
    while spent(hi) <= samples_left and hi < 1e12:
        lo, hi = hi, hi * 2
    while hi - lo > 1e-9 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if spent(mid) <= samples_left else (lo, mid)
    return targets(lo)[where]


def neyman_bound(relvar: np.ndarray, cost: np.ndarray) -> float:
    """The most an allocation of one estimator's samples can gain over the uniform one, in
    relMSE x time: with per-pixel per-sample relative variance s_i^2 = relvar_i and seconds
    per sample c_i, samples in proportion to s_i / sqrt(c_i) (Neyman) give
    (sum s_i^2)(sum c_i) / (sum s_i sqrt(c_i))^2 times uniform's (1: no gain)."""
    a = np.maximum(np.asarray(relvar, np.float64).ravel(), 0.0)
    c = np.broadcast_to(np.asarray(cost, np.float64), a.shape).ravel()
    den = float((np.sqrt(a * c)).sum()) ** 2
    return float(a.sum() * c.sum() / den) if den > 0 else 1.0


def allocation_gain(relvar: np.ndarray, cost: np.ndarray, counts: np.ndarray) -> float:
    """What the counts n_i gain over uniform, in relMSE x time, for per-pixel per-sample
    relative variances relvar_i and seconds per sample c_i: uniform's
    (sum a_i)(sum c_i) / P^2 over (mean a_i / n_i)(sum n_i c_i) (neyman_bound's measure)."""
    a = np.maximum(np.asarray(relvar, np.float64).ravel(), 0.0)
    c = np.broadcast_to(np.asarray(cost, np.float64), a.shape).ravel()
    n = np.asarray(counts, np.float64).ravel()
    p = a.size
    err = np.divide(a, n, out=np.zeros_like(a), where=n > 0).sum() / p
    uniform = a.sum() * c.sum() / p
    plan = err * float((n * c).sum())
    return float(uniform / plan) if plan > 0 else 1.0
