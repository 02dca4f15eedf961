"""manylights.analysis.intervals: Student-t quantiles against published values, intervals by
hand, slopes on power laws, and the coverage of the 95 % interval across R = 4 runs of a
synthetic relMSE measured statistically, with the power to see a wrong interval."""

import math

import numpy as np
import pytest

from manylights.analysis.intervals import (betainc, loglog_slope, mean_interval, t_cdf,
                                           t_quantile)
from manylights.analysis.metrics import EPS


@pytest.mark.parametrize("df, q", [(1, 12.706204736174698), (2, 4.302652729749464),
                                   (3, 3.182446305284263), (4, 2.7764451051977934),
                                   (10, 2.2281388519862744), (30, 2.0422724563012373),
                                   (1000, 1.9623390808264078)])
def test_t_quantile_matches_published_values(df, q):
    assert t_quantile(0.975, df) == pytest.approx(q, rel=1e-9)
    assert t_quantile(0.025, df) == pytest.approx(-q, rel=1e-9)
    assert t_cdf(q, df) == pytest.approx(0.975, abs=1e-12)


def test_betainc_and_t_cdf_closed_forms():
    assert betainc(1.0, 1.0, 0.3) == pytest.approx(0.3, rel=1e-13)      # uniform
    assert betainc(2.0, 1.0, 0.3) == pytest.approx(0.09, rel=1e-13)     # x^2
    # Student t with 1 dof is Cauchy: P(T <= t) = 1/2 + atan(t) / pi.
    for t in (-3.0, -0.5, 0.0, 0.7, 10.0):
        assert t_cdf(t, 1) == pytest.approx(0.5 + math.atan(t) / math.pi, abs=1e-13)


def test_mean_interval_by_hand():
    iv = mean_interval([1.0, 2.0, 3.0, 4.0])
    half = 3.182446305284263 * math.sqrt(5.0 / 3.0) / 2.0  # sd = sqrt(5/3), n = 4
    assert iv.mean == 2.5 and iv.n == 4 and iv.sd == pytest.approx(math.sqrt(5.0 / 3.0))
    assert iv.lo == pytest.approx(2.5 - half) and iv.hi == pytest.approx(2.5 + half)
    one = mean_interval([0.3])
    assert one.mean == 0.3 and one.lo is None and one.hi is None
    cut = mean_interval([0.01, 0.02, 0.5, 0.01], lower=0.0)  # a relMSE cannot be negative
    assert cut.lo == 0.0 and cut.hi > cut.mean
    with pytest.raises(ValueError):
        mean_interval([1.0, float("nan")])


def test_loglog_slope_is_exact_on_a_power_law():
    t = [0.5, 1.0, 2.0, 4.0, 8.0]
    assert loglog_slope(t, [3.0 * x ** -1.0 for x in t]) == pytest.approx(-1.0, abs=1e-12)
    assert loglog_slope(t, [0.2 * x ** -0.5 for x in t]) == pytest.approx(-0.5, abs=1e-12)
    assert loglog_slope([1.0, 1.0], [1.0, 2.0]) is None
    assert loglog_slope([1.0, 2.0, 0.0], [1.0, 0.5, 3.0]) == pytest.approx(-1.0)


def _coverage(z_or_t: float, repetitions: int, runs: int, seed: int) -> tuple[float, float]:
    """Repeat `repetitions` times: R = `runs` independent synthetic renders of 600 pixel
    values, each the mean of 4 samples ref * Gamma(0.5, 2) (mean ref, variance 2 ref^2: a
    skewed, heavy-ish tailed estimator); the R relMSEs' interval mean +- q sd / sqrt(R).
    Returns (how often it covered the exact expected relMSE, that expectation)."""
    rng = np.random.default_rng(seed)
    ref = rng.uniform(0.0, 2.0, size=600)
    spp = 4
    expected = float(np.mean(2.0 * ref ** 2 / spp / (ref ** 2 + EPS)))
    # The sum of spp Gamma(0.5, 2) samples is Gamma(0.5 spp, 2).
    x = ref * rng.gamma(0.5 * spp, 2.0, size=(repetitions, runs, ref.size)) / spp
    rel = ((x - ref) ** 2 / (ref ** 2 + EPS)).mean(axis=2)       # (repetitions, runs)
    mean = rel.mean(axis=1)
    half = z_or_t * rel.std(axis=1, ddof=1) / math.sqrt(runs)
    return float(np.mean((mean - half <= expected) & (expected <= mean + half))), expected


def test_interval_covers_the_expected_relmse_at_its_nominal_rate():
    """Coverage over 4000 repetitions of R = 4 runs. The binomial sd of a coverage of 0.95
    is 0.0034, so the tolerance +-0.02 is about 6 sd: a correct interval fails it with
    probability < 1e-8 (fixed seed: the result is deterministic anyway). Power: the normal
    quantile 1.96 in place of t(0.975, 3) = 3.18 (a common mistake with few runs) covers
    about 86 %, and sd / R in place of sd / sqrt(R) about 80 %; the test shows both fail the
    same tolerance, and that mean_interval computes the interval being tested."""
    runs, reps = 4, 4000
    q = t_quantile(0.975, runs - 1)
    cover, expected = _coverage(q, reps, runs, seed=11)
    assert abs(cover - 0.95) <= 0.02, cover
    wrong_z, _ = _coverage(1.96, reps, runs, seed=11)
    wrong_sd, _ = _coverage(q / math.sqrt(runs), reps, runs, seed=11)
    assert abs(wrong_z - 0.95) > 0.05 and abs(wrong_sd - 0.95) > 0.05, (wrong_z, wrong_sd)
    # The library's interval is the one measured above.
    rng = np.random.default_rng(3)
    v = rng.uniform(0.1, 0.2, size=runs)
    iv = mean_interval(v)
    assert iv.hi - iv.mean == pytest.approx(q * v.std(ddof=1) / math.sqrt(runs))
    assert 0.0 < expected < 1.0
