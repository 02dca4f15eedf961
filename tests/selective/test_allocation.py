"""The variance plan's decisions (manylights.selective.allocation), without a device: trial pixels,
tile order, the choice of estimator per region and the sqrt(a / c) allocation."""

import numpy as np
import pytest

from manylights.selective.allocation import (MIN_TRIAL_PIXELS, Trial, allocate, allocate_levels,
                                             allocation_gain, choice_flip_rate,
                                             choose_estimators, neyman_bound, option_label,
                                             tile_order, trial_pixels)
from manylights.renderer.options import RenderOptions


def test_trial_pixels_one_per_block_inside_the_image():
    w, h, s = 50, 21, 4
    p = trial_pixels(w, h, s)
    x, y = p % w, p // w
    assert np.all(np.diff(p.astype(np.int64)) > 0) and x.max() < w and y.max() < h
    blocks = (y // s) * 100 + x // s
    assert len(np.unique(blocks)) == len(p)                      # at most one per block
    assert len(p) == len(range(2, w, s)) * len(range(2, h, s))   # every full block has one
    assert len(np.unique((x % s) * s + y % s)) == s * s          # not one place in each
    assert np.array_equal(p, trial_pixels(w, h, s))              # the same every time
    assert trial_pixels(3, 1, 8).tolist() in ([0], [1], [2])     # an image under one block


def test_trial_pixels_mean_is_the_images_on_a_regular_pattern():
    """A quantity on one pixel in every 4 x 4 block at the same place (the edges of a grid
    of small lights): its mean over the trial grid estimates the image's, 1/16. One place
    per block hits it with probability 1/16, so over 64 x 48 blocks the grid's mean has a
    standard deviation of sqrt(1/16 * 15/16 / 3072) = 0.0044; the bound is 4 of them (a
    fixed grid at one place in every block gets 0 or 1)."""
    w, h, s = 256, 192, 4
    x, y = np.meshgrid(np.arange(w), np.arange(h))
    for place in ((1, 3), (2, 2), (0, 0)):
        v = ((x % s == place[0]) & (y % s == place[1])).astype(float).ravel()
        grid = v[trial_pixels(w, h, s)]
        assert abs(grid.mean() - v.mean()) < 4 * 0.0044, place


def test_tile_order_is_a_permutation_covering_tiles():
    w, h = 16, 8
    p = tile_order(np.arange(w * h, dtype=np.uint32), w)
    assert sorted(p) == list(range(w * h))
    # On the Z curve every run of 4^k pixels aligned to 4^k is a 2^k x 2^k tile.
    for start in range(0, w * h, 64):
        x, y = p[start:start + 64] % w, p[start:start + 64] // w
        assert x.max() - x.min() == 7 and y.max() - y.min() == 7
    # A subset keeps the order of the whole (it is sorted by the same key).
    sub = np.random.default_rng(1).choice(w * h, 40, replace=False).astype(np.uint32)
    rank = {int(v): i for i, v in enumerate(p)}
    got = [rank[int(v)] for v in tile_order(sub, w)]
    assert got == sorted(got)


def test_option_label_names_what_differs():
    base = RenderOptions("power")
    assert option_label(RenderOptions("ris"), base) == "ris"
    assert option_label(RenderOptions("ris", candidates=4), base) == "ris(candidates=4)"


def _trial(label, a, seconds):
    return Trial(RenderOptions(), label, np.asarray(a, float), seconds)


def test_choose_estimators_compares_on_each_regions_own_pixels():
    n = 3 * MIN_TRIAL_PIXELS
    region = np.repeat([0, 1, 2], [n, n, MIN_TRIAL_PIXELS - 1])
    # A is twice as good as B in region 0 and three times worse in region 1.
    a_A = np.concatenate([np.full(n, 1.0), np.full(n, 3.0), np.full(MIN_TRIAL_PIXELS - 1, 9.0)])
    a_B = np.concatenate([np.full(n, 2.0), np.full(n, 1.0), np.full(MIN_TRIAL_PIXELS - 1, 1.0)])
    trials = [_trial("A", a_A, 1.0), _trial("B", a_B, 1.0)]
    choice, scores = choose_estimators(trials, region, [0, 1, 2, 7], fallback=0)
    assert choice == {0: 0, 1: 1, 2: 0, 7: 0}      # 2 and 7: too few trial pixels
    assert scores[0]["relative_cost"] == {"A": 1.0, "B": 2.0}
    assert scores[2]["chosen_by"].startswith("fallback")
    # Cost counts as much as variance: B at a third of A's time wins region 0 as well.
    trials[1].seconds_per_sample = 1 / 3
    assert choose_estimators(trials, region, [0], fallback=0)[0] == {0: 1}
    # The pilot's candidate keeps its samples: its score is discounted before comparing.
    trials[1].seconds_per_sample = 0.4             # B 20 % better than A in region 0
    assert choose_estimators(trials, region, [0], 0, keep=0, discount={0: 0.75})[0] == {0: 0}
    assert choose_estimators(trials, region, [0], 0, keep=0, discount={0: 1.0})[0] == {0: 1}
    # Within TOLERANCE of each other, the first in the trials' order (or the kept one).
    trials[1].seconds_per_sample = 0.47            # B 6 % better
    assert choose_estimators(trials, region, [0], 0)[0] == {0: 0}
    assert choose_estimators(trials[::-1], region, [0], 0)[0] == {0: 0}   # B first now


def test_choose_estimators_keeps_the_pilots_unless_the_trial_is_conclusive():
    """Per-pixel variances from 8 samples are noisy: on few pixels another candidate must
    beat the pilot's by SWITCH_Z standard errors of the paired differences, or by more than
    TOLERANCE."""
    rng = np.random.default_rng(3)
    n = 20
    region = np.zeros(n, int)
    base = rng.lognormal(0, 1, n)                # the pixels' own spread, shared by both
    noisy = base * rng.lognormal(0, 1.0, n)      # B: 8-sample estimates, no better on average
    trials = [_trial("A", base, 1.0), _trial("B", noisy * 0.8 * base.mean() / noisy.mean(), 1.0)]
    # B's mean is lower, but so noisy that its pessimistic score (raised by SWITCH_Z
    # standard errors) is not; once B is as steady as A, its lower mean wins.
    assert choose_estimators(trials, region, [0], 0)[0] == {0: 0}
    steady = [_trial("A", base, 1.0), _trial("B", base * 0.8, 1.0)]
    assert choose_estimators(steady, region, [0], 0)[0] == {0: 1}
    assert choose_estimators(trials, region, [0], 0, keep=0)[0] == {0: 0}  # not significantly
    trials[1] = _trial("B", base * 0.5, 1.0)     # twice as good on every pixel
    assert choose_estimators(trials, region, [0], 0, keep=0)[0] == {0: 1}


def test_allocate_follows_sqrt_a_over_c_and_fits_the_budget():
    size = {0: 1000, 1: 500, 2: 100}
    a = {0: 0.01, 1: 0.16, 2: 1.0}
    c = {0: 1.0, 1: 1.0, 2: 4.0}
    zero = dict.fromkeys(size, 0)
    n, fits = allocate(size, a, c, dict.fromkeys(size, 1), zero, 100_000)
    assert fits
    spent = sum(size[j] * n[j] for j in size)
    assert spent <= 100_000 and spent > 0.98 * 100_000
    # n_j = round(k sqrt(a_j / c_j)) for one k: the intervals of k each n_j allows meet.
    root = {j: np.sqrt(a[j] / c[j]) for j in size}
    assert max((n[j] - 0.5) / root[j] for j in size) <= min((n[j] + 0.5) / root[j] for j in size)
    # Floors bind; samples kept from a pilot are not spent again.
    n2, fits = allocate(size, a, c, {0: 8, 1: 8, 2: 8}, {0: 8, 1: 8, 2: 8}, 8_000)
    assert fits and n2[0] == 8 and n2[2] > n2[1] > 8
    assert sum(size[j] * (n2[j] - 8) for j in size) <= 8_000
    n3, fits = allocate(size, a, c, {0: 8, 1: 8, 2: 8}, zero, 100)
    assert not fits and n3 == {0: 8, 1: 8, 2: 8}


def test_allocate_minimises_relmse_times_time():
    """relMSE x time = (sum w a / n) (sum w n c) is at its minimum at n ~ sqrt(a / c): no
    random reallocation of the same samples does better (up to the rounding to integers)."""
    rng = np.random.default_rng(7)
    m = 8
    size = dict(enumerate(rng.integers(50, 500, m).tolist()))
    a = dict(enumerate(rng.lognormal(0, 1.5, m).tolist()))
    c = dict(enumerate(rng.uniform(0.5, 2.0, m).tolist()))
    budget = 200 * sum(size.values())
    n, _ = allocate(size, a, c, dict.fromkeys(size, 1), dict.fromkeys(size, 0), budget)

    def score(n):
        w = np.array([size[j] for j in size], float)
        nn = np.array([n[j] for j in size], float)
        aa, cc = np.array([a[j] for j in size]), np.array([c[j] for j in size])
        return (w * aa / nn).sum() * (w * nn * cc).sum()

    best = score(n)
    for _ in range(200):
        f = rng.lognormal(0, 0.5, m)
        other = {j: max(1.0, n[j] * f[j]) for j in size}
        assert score(other) >= best * (1 - 1e-3)
    uniform = {j: 200 for j in size}
    assert score(uniform) > 1.2 * best


@pytest.mark.parametrize("bad", [{"relvar": -1.0}, {"cost": 0.0}])
def test_allocate_degenerate_inputs_stay_finite(bad):
    size, a, c = {0: 10, 1: 10}, {0: 1.0, 1: 1.0}, {0: 1.0, 1: 1.0}
    if "relvar" in bad:
        a[1] = bad["relvar"]
    else:
        c[1] = bad["cost"]
    n, fits = allocate(size, a, c, {0: 1, 1: 1}, {0: 0, 1: 0}, 200)
    assert fits and n[1] == 1 and n[0] > 1


def test_allocate_levels_spends_the_samples_as_sqrt_a_over_c():
    level = np.array([0, 0, 1, 1, 2, 2])
    a = np.array([1.0, 1.0, 4.0, 4.0, 16.0, 16.0])
    c = np.ones(6)
    counts = np.array([4, 4, 4, 4, 4, 4])
    t = allocate_levels(level, a, c, counts, 7 * 6 * 2 - 24)   # room for 14 per pixel...
    assert (t - counts).sum() <= 7 * 12 - 24
    # ...shared as 1 : 2 : 4 (sqrt of a), never below what a pixel has.
    assert np.all(t >= counts) and t[0] == t[1] and t[2] == t[3] and t[4] == t[5]
    assert abs(t[2] / t[0] - 2) < 0.35 and abs(t[4] / t[2] - 2) < 0.35
    # A pixel already above its level's share keeps its samples and is not counted again.
    counts2 = np.array([40, 4, 4, 4, 4, 4])
    t2 = allocate_levels(level, a, c, counts2, 60)
    assert t2[0] == 40 and (t2 - counts2).sum() <= 60
    # Dearer samples get fewer: same a, cost 4x -> half the samples.
    t3 = allocate_levels(np.array([0, 1]), np.array([1.0, 1.0]), np.array([1.0, 4.0]),
                         np.array([1, 1]), 298)
    assert abs(t3[0] / t3[1] - 2) < 0.05
    assert np.array_equal(allocate_levels(level, a, c, counts, 0), counts)


def test_neyman_allocation_reaches_the_bound_and_nothing_beats_it():
    rng = np.random.default_rng(2)
    a = rng.lognormal(0, 1.5, 500)
    c = rng.uniform(0.5, 2.0, 500)
    bound = neyman_bound(a, c)
    assert bound == pytest.approx(a.sum() * c.sum() / np.sqrt(a * c).sum() ** 2)
    # Uniform gains nothing; samples in proportion to sigma / sqrt(c) gain the bound.
    assert allocation_gain(a, c, np.full(500, 7.0)) == pytest.approx(1.0)
    assert allocation_gain(a, c, 3.0 * np.sqrt(a / c)) == pytest.approx(bound)
    for _ in range(20):
        assert allocation_gain(a, c, rng.uniform(1, 10, 500)) <= bound * (1 + 1e-12)
    # Equal variances and costs: nothing to gain.
    assert neyman_bound(np.ones(10), np.ones(10)) == pytest.approx(1.0)


def test_allocate_levels_spends_seconds_under_a_time_budget():
    rng = np.random.default_rng(4)
    n = 2000
    level = rng.integers(0, 4, n)
    a = np.array([0.1, 0.5, 2.0, 8.0])[level]
    c = rng.choice([1e-6, 3e-6], n)             # two estimators' seconds per sample
    counts = np.full(n, 4)
    seconds = 0.05
    t = allocate_levels(level, a, c, counts, seconds, spend=c)
    spent = float(((t - counts) * c).sum())
    assert spent <= seconds and spent > 0.97 * seconds
    assert np.all(t >= counts)
    # Within a level the target is one count: sqrt(sum a / sum c) for the level.
    for lv in range(4):
        assert len(np.unique(t[level == lv])) == 1
    assert t[level == 3][0] > t[level == 0][0]


def test_the_choice_is_steady_and_its_flip_rate_says_how_steady():
    rng = np.random.default_rng(5)
    n = 400
    region = np.zeros(n, int)
    base = rng.lognormal(0, 1, n)
    clear = [_trial("A", base, 1.0), _trial("B", base / 3, 1.0)]
    choice, _ = choose_estimators(clear, region, [0], 0)
    assert choice == {0: 1}
    assert choice_flip_rate(clear, region, [0], 0, choice) == {0: 0.0}
    # Two candidates alike but for noise: the lowest mean would flip half the time between
    # redraws; the steady rule takes the first plausible one nearly always.
    tie = [_trial("A", base * rng.lognormal(0, 0.5, n), 1.0),
           _trial("B", base * rng.lognormal(0, 0.5, n), 1.0)]
    choice, _ = choose_estimators(tie, region, [0], 0)
    assert choice == {0: 0}
    assert choice_flip_rate(tie, region, [0], 0, choice)[0] < 0.1
    # A candidate that rendered only some trial pixels (NaN elsewhere) is compared with the
    # others on the pixels both rendered.
    part = base / 3
    part[100:] = np.nan
    mixed = [_trial("A", base, 1.0), _trial("B", part, 1.0)]
    assert choose_estimators(mixed, region, [0], 0)[0] == {0: 1}
    assert mixed[1].pixels == 100
