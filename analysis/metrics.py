"""Image error metrics against a reference, efficiency, and time to reach a target error.

All metrics average over every pixel and every channel of (H, W, 3) (or any same-shape)
arrays, in float64:

- relMSE = mean((x - ref)^2 / (ref^2 + eps)), eps = 1e-2 (DESIGN.md, "Measuring");
- MSE    = mean((x - ref)^2);
- MARE   = mean(|x - ref| / (|ref| + eps)), the mean absolute relative error, eps = 1e-2
  (for a non-negative reference, as radiance is, |ref| + eps = ref + eps);
- efficiency = 1 / (relMSE * seconds): the larger the better; for an unbiased estimator
  relMSE falls as 1/time, so efficiency is roughly constant along one estimator's curve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EPS = 1e-2


def _pair(x, ref):
    x = np.asarray(x, np.float64)
    ref = np.asarray(ref, np.float64)
    if x.shape != ref.shape:
        raise ValueError(f"image shape {x.shape} differs from the reference's {ref.shape}")
    return x, ref


def relmse(x, ref, eps: float = EPS) -> float:
    """Relative mean squared error: mean over pixels and channels of (x-ref)^2/(ref^2+eps)."""
    x, ref = _pair(x, ref)
    return float(np.mean((x - ref) ** 2 / (ref * ref + eps)))


def mse(x, ref) -> float:
    """Mean squared error: mean over pixels and channels of (x-ref)^2."""
    x, ref = _pair(x, ref)
    return float(np.mean((x - ref) ** 2))


def mare(x, ref, eps: float = EPS) -> float:
    """Mean absolute relative error: mean over pixels and channels of |x-ref|/(|ref|+eps)."""
    x, ref = _pair(x, ref)
    return float(np.mean(np.abs(x - ref) / (np.abs(ref) + eps)))


def relmse_map(x, ref, eps: float = EPS) -> np.ndarray:
    """Per-pixel relative squared error, averaged over channels: (H, W)."""
    x, ref = _pair(x, ref)
    e = (x - ref) ** 2 / (ref * ref + eps)
    return e.mean(axis=-1) if e.ndim == 3 else e


def expected_relmse(variance, ref, eps: float = EPS) -> float:
    """The expected relMSE of an unbiased image with per-pixel variance of the mean
    `variance` about `ref`: mean(variance / (ref^2 + eps)). Used to estimate a reference's
    own error from its variance channels."""
    v, ref = _pair(variance, ref)
    return float(np.mean(v / (ref * ref + eps)))


def efficiency(error: float, seconds: float) -> float | None:
    """1 / (error * seconds); None when either is zero or not finite (undefined)."""
    if not (error > 0 and seconds > 0 and math.isfinite(error) and math.isfinite(seconds)):
        return None
    return 1.0 / (error * seconds)


@dataclass(frozen=True)
class TimeToTarget:
    """`seconds` is None when the target is never reached by the measured points;
    `how` is 'interpolated' (between two measured points, linearly in log time against
    log error), 'first-point' (the first, cheapest point already reaches it: `seconds` is
    then an upper bound, since nothing is extrapolated below it) or 'not-reached'."""
    seconds: float | None
    how: str


def time_to_target_detail(seconds, errors, target: float) -> TimeToTarget:
    """The time at which an error curve first reaches `target`.

    Points are sorted by time. The first point with error <= target and the point before
    it are joined by a straight line in (log time, log error), on which a power law
    error = c * time^-a is exact, and the time where that line meets `target` is returned.
    Nothing is extrapolated: beyond the last point the answer is None ('not-reached'), and
    before the first point it is that point's time ('first-point', an upper bound)."""
    if not target > 0:
        raise ValueError(f"the target must be positive (got {target})")
    pts = sorted((float(t), float(e)) for t, e in zip(seconds, errors)
                 if t is not None and e is not None and math.isfinite(t) and math.isfinite(e)
                 and t > 0 and e >= 0)
    for i, (t1, e1) in enumerate(pts):
        if e1 > target:
            continue
        if i == 0:
            return TimeToTarget(t1, "first-point")
        t0, e0 = pts[i - 1]
        if e1 <= 0:  # an exact image: no logarithm; the segment's end is the honest bound
            return TimeToTarget(t1, "interpolated")
        f = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
        return TimeToTarget(math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0))),
                            "interpolated")
    return TimeToTarget(None, "not-reached")


def time_to_target(seconds, errors, target: float) -> float | None:
    """Seconds to reach `target` error on the log-log curve through (seconds, errors);
    None if never reached (no extrapolation). See time_to_target_detail."""
    return time_to_target_detail(seconds, errors, target).seconds
