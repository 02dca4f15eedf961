"""Variance maps: arrays in, arrays out.

- A render's per-pixel variance of the pixel mean comes from its sum and sum of squares
  (RenderResult.variance): s^2 / n with the unbiased sample variance s^2.
- `across_runs_variance(means)`: the sample variance (ddof=1) over R independent renders'
  pixel means, i.e. an estimate of the variance of *one* render's pixel mean.
- `variance_ratio(across, estimated)`: across-runs variance over the (run-averaged)
  sum/sum-of-squares estimate: a check of the estimate, whose mean over pixels is ~1 when
  both are right (`ratio_check` states the bound).
- `relative_variance(mean, var)` = var / (mean^2 + eps), eps = 1e-2: each pixel's
  expected contribution to relMSE (metrics.relmse).
- `render_variance_study`: R renders with warm timings: the program is built and a 1-spp
  render run through the same pass loop before the first timed run, and both are reported
  apart (setup_seconds, warmup_seconds).
"""

from __future__ import annotations

import math

import numpy as np

from .metrics import EPS

__all__ = ["relative_variance", "across_runs_variance", "variance_ratio", "ratio_check",
           "channel_mean", "summary", "render_variance_study"]


def relative_variance(mean, var, eps: float = EPS) -> np.ndarray:
    """var / (mean^2 + eps), elementwise."""
    mean = np.asarray(mean, np.float64)
    return np.asarray(var, np.float64) / (mean * mean + eps)


def across_runs_variance(means) -> np.ndarray:
    """Sample variance (ddof=1) over axis 0 of R >= 2 stacked independent pixel means
    (R, H, W, 3): an estimate of the variance of one render's pixel mean."""
    m = np.asarray(means, np.float64)
    if m.shape[0] < 2:
        raise ValueError("the across-runs variance needs at least 2 runs")
    return m.var(axis=0, ddof=1)


def variance_ratio(across, estimated) -> tuple[np.ndarray, int]:
    """across / estimated, elementwise, where estimated > 0; 1 where both are 0 (a
    deterministic pixel, consistently); 0 where only the estimate is 0 (an inconsistency,
    counted). Returns (ratio, number of inconsistent values)."""
    a = np.asarray(across, np.float64)
    e = np.asarray(estimated, np.float64)
    pos = e > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(pos, a / np.where(pos, e, 1.0), np.where(a == 0, 1.0, 0.0))
    return r, int((~pos & (a != 0)).sum())


def ratio_check(across, estimated, runs: int, spp: int) -> dict:
    """The mean over pixels of across/estimated (where estimated > 0) and the bound it
    should fall within when the variance-of-mean estimate is right.

    `estimated` is the average over the `runs` renders of each one's sum/sum-of-squares
    estimate (each from `spp` samples). Each pixel's across-runs sample variance is
    sigma^2 * chi2(R-1) / (R-1): the per-pixel ratio has mean 1 and variance 2/(R-1), so
    the mean over P pixels (channels of one pixel are correlated, so P counts pixels, not
    values) has standard deviation sd = sqrt(2 / ((R-1) P)). The noise in the denominator
    biases a ratio upwards by about Var(est)/E(est)^2, which is 2/(R(n-1)) for Gaussian
    samples; heavier-tailed samples have more, so twice that is allowed. The bound is
    |mean - 1| <= 4 sd + 4 / (R (n - 1)); it presumes pixel means close to Gaussian (the
    central limit at n samples), so a very heavy-tailed estimator at few samples can
    exceed it without being wrong."""
    a = np.asarray(across, np.float64)
    e = np.asarray(estimated, np.float64)
    pos = e > 0
    vals = a[pos] / e[pos]
    pixels = int(pos.reshape(-1, pos.shape[-1]).any(axis=1).sum()) if pos.ndim == 3 else int(pos.sum())
    if vals.size == 0 or runs < 2 or spp < 2:
        return {"ratio_mean": None, "ratio_sd": None, "ratio_bound": None,
                "ratio_within_bound": None, "ratio_pixels": pixels}
    sd = math.sqrt(2.0 / ((runs - 1) * max(pixels, 1)))
    bound = 4.0 * sd + 4.0 / (runs * (spp - 1))
    mean = float(vals.mean())
    return {"ratio_mean": mean, "ratio_of_sums": float(a[pos].sum() / e[pos].sum()),
            "ratio_sd": sd, "ratio_bound": bound,
            "ratio_within_bound": bool(abs(mean - 1.0) <= bound), "ratio_pixels": pixels}


def channel_mean(x) -> np.ndarray:
    """(H, W, 3) -> (H, W): the mean of the channels (what the false-colour PNGs show; a
    luminance of a variance would need the channels' covariances)."""
    x = np.asarray(x, np.float64)
    return x.mean(axis=-1) if x.ndim == 3 else x


def _stats(x) -> dict:
    x = np.asarray(x, np.float64).ravel()
    return {"mean": float(x.mean()), "median": float(np.median(x)),
            "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def summary(mean, var, eps: float = EPS, across=None, estimated=None, runs: int = 1,
            spp: int = 1) -> dict:
    """The numbers variance.json reports: statistics of the variance and relative variance
    maps (over pixels and channels), the expected relMSE of the image (= mean relative
    variance) and, with runs, of the across-runs variance and the ratio check."""
    rv = relative_variance(mean, var, eps)
    out = {"variance": _stats(var), "relvar": _stats(rv), "expected_relmse": float(rv.mean()),
           "zero_variance_values": int((np.asarray(var) == 0).sum())}
    if across is not None:
        out["across"] = _stats(across)
        out["across_relvar"] = _stats(relative_variance(mean, across, eps))
        out.update(ratio_check(across, estimated, runs, spp))
        _, bad = variance_ratio(across, estimated)
        out["ratio_inconsistent_values"] = bad
    return out


def render_variance_study(scene, options, spp: int, runs: int = 1, seed: int = 0,
                          device: str | None = None, pass_size: int | None = None,
                          renderer=None, eps: float = EPS) -> dict:
    """Render `runs` independent renders (seeds seed, seed+1, ...) of `spp` samples with one
    Renderer and compute the maps. Returns a dict of arrays and numbers: mean, variance,
    relvar (of the first render, seed `seed`); with runs >= 2 also across, estimated (the
    run-averaged estimate), ratio; the first render's RenderResult as 'first', the seeds,
    the set-up (setup_seconds: building the Renderer, of which compile_seconds; 0 for a
    given renderer), warmup_seconds (a 1-spp render before the timed ones, its image
    dropped), the timed runs' kernel and wall seconds (summed, and per run as
    run_kernel_seconds, run_wall_seconds), and 'summary' (see `summary`)."""
    import time

    from manylights.errors import ManylightsError
    from manylights.renderer.loop import render
    from manylights.renderer.passes import Renderer
    if spp < 2:
        raise ManylightsError(f"a variance map needs at least 2 samples per pixel (got {spp})")
    if runs < 1:
        raise ManylightsError(f"--runs must be at least 1 (got {runs})")
    if not (0 <= seed and seed + runs <= 2**32):
        raise ManylightsError("seeds must fit in 32 bits")
    t0 = time.perf_counter()
    r = renderer or Renderer(scene, options, device)
    setup = time.perf_counter() - t0 if renderer is None else 0.0
    t0 = time.perf_counter()
    render(scene, r.options, spp=1, seed=seed, pass_size=1, renderer=r)
    warmup = time.perf_counter() - t0
    results = []
    for i in range(runs):
        results.append(render(scene, r.options, spp=spp, seed=seed + i, pass_size=pass_size,
                              renderer=r))
    first = results[0]
    walls = [float(x.metadata["wall_seconds"]) for x in results]
    kernels = [float(x.metadata["kernel_seconds"]) for x in results]
    out = {"first": first, "mean": first.mean, "variance": first.variance,
           "relvar": relative_variance(first.mean, first.variance, eps),
           "seeds": [seed + i for i in range(runs)], "runs": runs, "spp": spp,
           "setup_seconds": setup,
           "compile_seconds": float(r.compile_seconds) if renderer is None else 0.0,
           "warmup_seconds": warmup,
           "kernel_seconds": sum(kernels), "wall_seconds": sum(walls),
           "run_kernel_seconds": kernels, "run_wall_seconds": walls,
           "nonfinite_samples": sum(x.metadata["nonfinite_samples"] for x in results)}
    across = estimated = None
    if runs >= 2:
        across = across_runs_variance(np.stack([x.mean for x in results]))
        estimated = np.mean(np.stack([x.variance for x in results]), axis=0)
        out["across"], out["estimated"] = across, estimated
        out["ratio"], _ = variance_ratio(across, estimated)
    out["summary"] = summary(first.mean, first.variance, eps, across, estimated, runs, spp)
    return out
