"""The statistics the other tests rely on, against known values and simulated data."""

import math

import numpy as np

from manylights.analysis.stats import (chi2_sf, chi2_test, normal_sf, sidak_alpha, tile_means,
                                       tile_z_test)


def test_chi2_sf_known_values():
    # Quantiles from standard tables: (x, dof, upper tail probability).
    for x, k, p in [(3.841458820694124, 1, 0.05), (6.634896601021214, 1, 0.01),
                    (18.307038053275146, 10, 0.05), (124.34211340400407, 100, 0.05),
                    (0.10258658877510106, 2, 0.95)]:
        assert math.isclose(chi2_sf(x, k), p, rel_tol=1e-9)
    assert chi2_sf(0.0, 3) == 1.0


def test_normal_sf_and_sidak():
    assert math.isclose(float(normal_sf(1.959963984540054)), 0.025, rel_tol=1e-9)
    a = sidak_alpha(0.05, 20)
    assert math.isclose(1 - (1 - a) ** 20, 0.05, rel_tol=1e-12)


def test_chi2_pools_small_cells_and_flags_zero_pdf_hits():
    exp = np.array([100.0, 100.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    obs = np.array([98, 103, 1, 2, 0, 1, 0, 0])
    r = chi2_test(obs, exp)
    assert r.cells == 3 and r.zero_pdf_hits == 0 and r.p_value > 0.5
    obs[-1] = 1
    assert not chi2_test(obs, exp).passed(0.01)


def test_chi2_calibrated_under_the_null():
    """Under a true hypothesis the p-values are uniform: about 5 % fall below 0.05."""
    rng = np.random.default_rng(5)
    pmf = rng.random(40) ** 3
    pmf /= pmf.sum()
    ps = np.array([chi2_test(rng.multinomial(2000, pmf), 2000 * pmf).p_value for _ in range(400)])
    frac = (ps < 0.05).mean()
    assert abs(frac - 0.05) < 4 * math.sqrt(0.05 * 0.95 / 400)


def test_tile_z_test_accepts_equal_and_rejects_shifted_means():
    rng = np.random.default_rng(9)
    truth = rng.uniform(0.2, 1.0, (64, 64, 3))
    var = np.full_like(truth, 0.01)
    a = truth + rng.normal(0, 0.1, truth.shape)
    b = truth + rng.normal(0, 0.1, truth.shape)
    assert tile_z_test(a, var, b, var, tile=8).passed
    c = b.copy()
    # One biased tile: 0.1 / sqrt(2 * 0.01 / 64) = 5.7 sigma, past the Sidak threshold for
    # 192 tests at 1 % (3.9 sigma).
    c[8:16, 8:16] += 0.1
    assert not tile_z_test(a, var, c, var, tile=8).passed
    assert tile_means(np.ones((17, 16)), 8).shape == (2, 2)
