"""Numbers (DESIGN.md): why light selection is built in float64, and that accumulators do not
overflow at extreme radiance. (A uniform number never reaching 1 is tested in test_rng.py.)"""

import numpy as np
import pytest

from manylights.renderer.accumulate import Accumulator
from manylights.lights.alias import build_alias_table, alias_pmf
from manylights.renderer.records import light_power
from manylights.lights.tree import build_light_tree
from manylights.scene.model import LIGHT_PARALLELOGRAM, Lights

N_MANY = 4_000_000
DECADES = 3


@pytest.fixture(scope="module")
def many_weights():
    rng = np.random.default_rng(2026)
    return 10.0 ** rng.uniform(0.0, DECADES, N_MANY)   # log-uniform over DECADES decades


def float32_prefix_sum_pmf(w):
    """What a float32 CDF (running sum in float32, as a naive device or host build does)
    gives each light: the step of the CDF at its index."""
    cdf = np.cumsum(w.astype(np.float32), dtype=np.float32)
    return np.diff(np.concatenate([[np.float32(0)], cdf])).astype(np.float64) / float(cdf[-1])


def test_float32_prefix_sum_loses_lights_and_the_alias_table_does_not(many_weights):
    w = many_weights
    p32 = float32_prefix_sum_pmf(w)
    lost = int(np.count_nonzero(p32 <= 0))
    # Past ~2^24 times the smallest weight a float32 running sum no longer moves when a small
    # weight is added: those lights can never be chosen although they have power (bias).
    # Measured: 1 282 169 of 4 000 000 lights (32 %) get probability 0 with these weights.
    assert lost > 100_000, lost
    # The shipped float64 build: every light with power gets pmf > 0, and the pmf the table
    # realises (after rounding prob to the device's 24-bit coin grid) sums to 1.
    table = build_alias_table(w)
    realised = alias_pmf(table, N_MANY)
    assert np.all(realised > 0)
    assert abs(realised.sum() - 1.0) < 1e-9
    assert np.array_equal(realised.astype(np.float32), table["pmf"][:N_MANY])
    # ... and close to the target pmf (rounding to 2^-24 moves it by at most 2^-24 / N per
    # cell, relative to a typical pmf of 1/N).
    target = w / w.sum()
    assert np.max(np.abs(realised - target) / target) < 1e-3


def test_alias_table_keeps_zero_power_lights_at_zero(many_weights):
    w = many_weights[:100_000].copy()
    w[::7] = 0.0
    realised = alias_pmf(build_alias_table(w), w.size)
    assert np.all(realised[w == 0] == 0)
    assert np.all(realised[w > 0] > 0)
    assert abs(realised.sum() - 1.0) < 1e-9


def test_light_tree_aggregates_power_in_float64(many_weights):
    # The tree build is ~12 us per light on this machine (48 s at 4M), so it gets a 1/8 slice
    # of the same weights; its float64 sums are what matter, not N.
    w = many_weights[:N_MANY // 8]
    n = w.size
    rng = np.random.default_rng(7)
    p = rng.uniform(-10, 10, (n, 3))
    side = 0.01
    e1 = np.zeros((n, 3)); e1[:, 0] = side
    e2 = np.zeros((n, 3)); e2[:, 2] = -side     # normal -y
    emission = np.repeat(w[:, None], 3, axis=1) / (np.pi * side * side)
    lights = Lights(np.full(n, LIGHT_PARALLELOGRAM, np.int32), p, e1, e2, emission)
    phi = light_power(lights)
    tree = build_light_tree(lights)
    assert tree.in_tree.all()
    root = tree.phi64[0]
    exact = float(np.sum(np.sort(phi)))   # numpy's pairwise sum of the sorted powers
    assert abs(root - exact) <= 1e-12 * exact
    # No node rounds to 0 in the float32 copy the device reads.
    nodes = tree.nodes
    assert np.all(nodes["phi"] > 0)
    # The float32 prefix sum of the same powers loses lights; the tree keeps each one a leaf
    # with positive power.
    assert np.count_nonzero(float32_prefix_sum_pmf(phi) <= 0) > 0


def test_accumulator_at_1e20_radiance():
    rng = np.random.default_rng(3)
    k, P = 256, 50
    x = (1e20 * rng.lognormal(0.0, 1.0, (k, P, 3))).astype(np.float32)
    x[:, 0, :] = np.float32(3e38)            # near FLT_MAX: its square overflows float32
    x[:, 1, :] = np.float32(1e20)            # constant pixel: variance exactly 0-ish
    acc = Accumulator(P)
    for i in range(0, k, 32):                # passes of 32 samples
        acc.add(x[i:i + 32])
    assert acc.nonfinite == 0
    assert np.all(acc.count == k)
    mean, var = acc.mean(), acc.variance_of_mean()
    assert np.isfinite(mean).all() and np.isfinite(var).all()
    assert np.all(var >= 0)
    x64 = x.astype(np.float64)
    ref_mean = x64.mean(axis=0)
    ref_var = x64.var(axis=0, ddof=1) / k            # two-pass reference
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-12)
    np.testing.assert_allclose(var[2:], ref_var[2:], rtol=1e-9)
    # Constant pixels: the one-pass formula may leave rounding of order eps * m^2, never more.
    assert np.all(var[:2] <= 1e-13 * mean[:2] ** 2)
    # Relative error of the pixel mean, what a Z-test divides by, is finite and small.
    assert np.all(np.sqrt(var[2:]) / mean[2:] < 1.0)
