"""Statistical tests used to check renders and samplers (no scipy needed).

- chi-square goodness of fit with cells pooled below 5 expected (as Mitsuba 3's chi2.py);
- Sidak-corrected per-tile Z-tests of one image's mean against another's;
- the special functions they need: the regularised upper incomplete gamma function
  (chi-square survival) and the normal survival function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _gammainc_lower_series(a: float, x: float) -> float:
    # P(a, x) = x^a e^-x / Gamma(a+1) * sum_n x^n / ((a+1)...(a+n))
    term = 1.0 / a
    total = term
    n = 0
    while abs(term) > abs(total) * 1e-16 and n < 10000:
        n += 1
        term *= x / (a + n)
        total += term
    return total * math.exp(-x + a * math.log(x) - math.lgamma(a))


def _gammainc_upper_cf(a: float, x: float) -> float:
    # Q(a, x) by Lentz's continued fraction, convergent for x > a + 1.
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return h * math.exp(-x + a * math.log(x) - math.lgamma(a))


def gammaincc(a: float, x: float) -> float:
    """Regularised upper incomplete gamma Q(a, x)."""
    if x <= 0.0:
        return 1.0
    if x < a + 1.0:
        return 1.0 - _gammainc_lower_series(a, x)
    return _gammainc_upper_cf(a, x)


def chi2_sf(x: float, dof: int) -> float:
    """P(X >= x) for X ~ chi-square with `dof` degrees of freedom."""
    return gammaincc(dof / 2.0, x / 2.0)


def normal_sf(z):
    """P(Z >= z) for a standard normal Z (vectorised)."""
    z = np.asarray(z, np.float64)
    return 0.5 * np.vectorize(math.erfc)(z / math.sqrt(2.0))


def sidak_alpha(alpha: float, num_tests: int) -> float:
    """Per-test significance so that `num_tests` independent tests together reject a true
    hypothesis with probability `alpha`."""
    return 1.0 - (1.0 - alpha) ** (1.0 / max(num_tests, 1))


@dataclass
class Chi2Result:
    statistic: float
    dof: int
    p_value: float
    cells: int
    zero_pdf_hits: int   # samples that fell where the expected count is 0 (an immediate failure)

    def passed(self, alpha: float) -> bool:
        return self.zero_pdf_hits == 0 and self.p_value > alpha


def chi2_test(observed, expected, min_expected: float = 5.0) -> Chi2Result:
    """Pearson chi-square of observed counts against expected counts.

    Cells whose expected count is below `min_expected` are pooled, smallest first, until the
    pool reaches it (as Mitsuba 3 does); a sample in a zero-expectation cell fails outright."""
    obs = np.asarray(observed, np.float64).ravel()
    exp = np.asarray(expected, np.float64).ravel()
    zero_hits = int(obs[exp <= 0].sum())
    keep = exp > 0
    obs, exp = obs[keep], exp[keep]
    order = np.argsort(exp, kind="stable")
    obs, exp = obs[order], exp[order]
    cells_o, cells_e = [], []
    pool_o = pool_e = 0.0
    for o, e in zip(obs, exp):
        if e >= min_expected and pool_e == 0.0:
            cells_o.append(o)
            cells_e.append(e)
            continue
        pool_o += o
        pool_e += e
        if pool_e >= min_expected:
            cells_o.append(pool_o)
            cells_e.append(pool_e)
            pool_o = pool_e = 0.0
    if pool_e > 0.0:  # a last pool below the threshold joins the smallest kept cell
        if cells_e:
            cells_o[0] += pool_o
            cells_e[0] += pool_e
        else:
            cells_o.append(pool_o)
            cells_e.append(pool_e)
    co, ce = np.array(cells_o), np.array(cells_e)
    stat = float(((co - ce) ** 2 / ce).sum())
    dof = max(len(co) - 1, 1)
    return Chi2Result(stat, dof, chi2_sf(stat, dof), len(co), zero_hits)


def tile_means(img: np.ndarray, tile: int) -> np.ndarray:
    """Mean over tile x tile blocks (the image is cropped to a whole number of tiles)."""
    h, w = img.shape[:2]
    th, tw = h // tile, w // tile
    x = img[: th * tile, : tw * tile]
    return x.reshape(th, tile, tw, tile, *img.shape[2:]).mean(axis=(1, 3))


@dataclass
class ZTestResult:
    z: np.ndarray            # per tile and channel
    p_values: np.ndarray
    alpha_per_test: float
    failures: int
    num_tests: int

    @property
    def passed(self) -> bool:
        return self.failures == 0

    def worst(self) -> float:
        return float(np.abs(self.z).max()) if self.z.size else 0.0


def tile_z_test(mean_a, var_a, mean_b, var_b, tile: int = 8, alpha: float = 0.01) -> ZTestResult:
    """Two-sided Z-test, per tile and channel, that two independent unbiased renders have the
    same expectation. var_* are per-pixel variances of the pixel means; a tile's mean has
    variance sum(var) / n^2. Tiles where both variances are 0 must match exactly. The
    per-test level is Sidak-corrected so the whole image is tested at `alpha`."""
    ma, mb = tile_means(mean_a, tile), tile_means(mean_b, tile)
    n = tile * tile
    va = tile_means(var_a, tile) / n
    vb = tile_means(var_b, tile) / n
    diff = ma - mb
    sd = np.sqrt(va + vb)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(sd > 0, diff / sd, np.where(diff == 0, 0.0, np.inf))
    p = 2.0 * normal_sf(np.abs(z))
    a = sidak_alpha(alpha, z.size)
    return ZTestResult(z, p, a, int((p < a).sum()), int(z.size))
