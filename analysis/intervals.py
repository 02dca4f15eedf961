"""Confidence intervals across independent runs, and log-log slopes (no scipy needed).

- `t_quantile(p, df)`: Student's t quantile, from the regularised incomplete beta function;
- `mean_interval(values)`: the mean of R independent values and its two-sided 95 % Student-t
  interval, mean +- t(0.975, R - 1) * sd / sqrt(R) (sd with ddof = 1). It covers the
  expectation at its nominal rate when the values are close to normal; a relMSE averages
  many pixels' errors, so across runs it is (tests/analysis/test_intervals.py measures the
  coverage);
- `loglog_slope(x, y)`: the least-squares slope of log y against log x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LEVEL = 0.95


def _betacf(a: float, b: float, x: float) -> float:
    # Continued fraction of the incomplete beta function (modified Lentz), x < (a+1)/(a+b+2).
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (tiny if abs(d) < tiny else d)
    h = d
    for m in range(1, 10000):
        m2 = 2 * m
        for num in (m * (b - m) * x / ((a + m2 - 1.0) * (a + m2)),
                    -(a + m) * (a + b + m) * x / ((a + m2) * (a + m2 + 1.0))):
            d = 1.0 + num * d
            d = 1.0 / (tiny if abs(d) < tiny else d)
            c = 1.0 + num / c
            c = tiny if abs(c) < tiny else c
            h *= d * c
        if abs(d * c - 1.0) < 1e-15:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                     + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with `df` degrees of freedom."""
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t > 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The t with P(T <= t) = p (bisection on t_cdf to 1e-12 relative)."""
    if not (0.0 < p < 1.0 and df > 0):
        raise ValueError(f"t_quantile needs 0 < p < 1 and df > 0 (got {p}, {df})")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Interval:
    """mean, its interval [lo, hi] (None with fewer than 2 values), sd (ddof = 1) and n."""
    mean: float
    lo: float | None
    hi: float | None
    sd: float | None
    n: int

    def as_dict(self, prefix: str) -> dict:
        return {prefix: self.mean, prefix + "_lo": self.lo, prefix + "_hi": self.hi,
                prefix + "_sd": self.sd}


def mean_interval(values, level: float = LEVEL, lower: float | None = None) -> Interval:
    """The mean of independent `values` and its two-sided Student-t interval at `level`.
    `lower`: a bound the quantity cannot pass (0 for a relMSE): the interval is its
    intersection with [lower, inf), so it never claims an impossible value."""
    v = np.asarray([float(x) for x in values], np.float64)
    if v.size == 0 or not np.isfinite(v).all():
        raise ValueError("mean_interval needs finite values")
    mean = float(v.mean())
    if v.size < 2:
        return Interval(mean, None, None, None, int(v.size))
    sd = float(v.std(ddof=1))
    half = t_quantile(0.5 + level / 2.0, v.size - 1) * sd / math.sqrt(v.size)
    lo = mean - half
    if lower is not None:
        lo = max(lo, lower)
    return Interval(mean, lo, mean + half, sd, int(v.size))


def loglog_slope(x, y) -> float | None:
    """Least-squares slope of log y against log x over the points with both positive and
    finite; None with fewer than two distinct x."""
    pts = [(math.log(a), math.log(b)) for a, b in zip(x, y)
           if a is not None and b is not None and a > 0 and b > 0
           and math.isfinite(a) and math.isfinite(b)]
    if len({p[0] for p in pts}) < 2:
        return None
    lx = np.array([p[0] for p in pts])
    ly = np.array([p[1] for p in pts])
    dx = lx - lx.mean()
    return float((dx * (ly - ly.mean())).sum() / (dx * dx).sum())
