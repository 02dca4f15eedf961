"""The learned estimator's counting of its learning window's outcomes (manylights.lights.
learner): records the host adds up, the same counts however the work-items' records are
split into launches or rendered again when they do not fit, and counts that agree with the
kernel's own shadow-ray counters."""

import numpy as np
import pytest

from manylights.constants import LEARNED_GROUPS, LEARNED_UNTIL
from manylights.lights import learned, learner
from manylights.renderer.loop import render
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene
from small_scenes import small_rooms


@pytest.fixture(scope="module")
def rooms():
    return small_rooms(32, 24)


def test_outcomes_per_sample_bounds_the_integrators():
    assert learner.outcomes_per_sample("direct", 2, 5, 1) == 1
    assert learner.outcomes_per_sample("direct", 2, 5, 3) == 3
    # path: next-event estimation at depths 1 .. max_depth - 1 (path.cl), none at max_depth 1
    assert learner.outcomes_per_sample("path", 5, 5, 2) == 8
    assert learner.outcomes_per_sample("path", 1, 5, 4) == 0
    assert learner.outcomes_per_sample("path", -1, 5, 1) == 5 + learner.UNBOUNDED_PATH_EXTRA


def test_group_sums_of_records_and_their_sum():
    """Sums per (cell, group) only where records fell, in the records' order by work-item;
    a later window's added key by key, as a dense running sum would."""
    rows = np.array([2, 0, 2, 1, 0])
    code = lambda cell, group, arrived: (cell * LEARNED_GROUPS + group) << 1 | arrived
    codes = np.array([code(5, 1, 1), code(5, 1, 0), code(0, 3, 1), code(5, 1, 1),
                      code(0, 3, 0)], np.uint32)
    values = np.array([[1, 10], [2, 20], [3, 30], [4, 40], [5, 50]], np.float32)
    a = learner.GroupSums.of_records(rows, codes, values)
    k53, k03 = 5 * LEARNED_GROUPS + 1, 3
    assert list(a.keys) == [k03, k53]
    assert list(a.trials) == [2, 3] and list(a.hits) == [1, 2]
    # Each record's moment (learned.record_moments: X^2 / r), added by work-item.
    m = {x: learned.record_moments(np.float64(x), np.float64(10 * x)) for x in range(1, 6)}
    assert list(a.moments) == [m[3] + m[5], m[2] + m[4] + m[1]]
    assert list(a.ratios) == [80, 70]
    b = learner.GroupSums.of_records(np.array([0]), np.array([code(9, 0, 1)], np.uint32),
                                     np.array([[0.5, 1.0]], np.float32))
    c = a + b
    assert list(c.keys) == [k03, k53, 9 * LEARNED_GROUPS]
    assert list(c.trials) == [2, 3, 1] and list(c.moments) == [*a.moments, 0.25]
    assert list(c.hits) == [1, 2, 1] and list(c.ratios) == [80, 70, 1]
    d = c + a                               # keys of both, and keys of one only
    assert list(d.keys) == [k03, k53, 9 * LEARNED_GROUPS]
    assert list(d.trials) == [4, 6, 1] and list(d.moments) == [*(2 * a.moments), 0.25]
    assert list(d.hits) == [2, 4, 1] and list(d.ratios) == [160, 140, 1]


def test_record_moments(monkeypatch):
    """A record's moment: X^2 / r (MOMENT 2, the default; 0 where r is), or its estimate X
    (MOMENT 1)."""
    x, r = np.array([2.0, 3.0, 0.0, 1.0]), np.array([4.0, 0.5, 2.0, 0.0])
    assert learned.MOMENT == 2
    assert list(learned.record_moments(x, r)) == [1.0, 18.0, 0.0, 0.0]
    monkeypatch.setattr(learned, "MOMENT", 1)
    assert list(learned.record_moments(x, r)) == list(x)


@pytest.mark.parametrize("dense", [True, False])
def test_sums_by_key_adds_in_input_order_with_either_method(monkeypatch, dense):
    """The per-key sums of sums_by_key are the float64 additions in input order, key by key
    (a plain loop here), whether it uses its dense slots or np.unique's sort: the same bits
    either way, so the tables never depend on which one a window's size picked."""
    from manylights.constants import LEARNED_CELLS
    from manylights.lights import learned
    monkeypatch.setattr(learned, "DENSE_SLOTS_MIN", 1 << 30 if dense else 0)
    monkeypatch.setattr(learned, "DENSE_SLOTS_PER_KEY", 4 if dense else 0)
    sorts = []
    unique = np.unique
    monkeypatch.setattr(np, "unique", lambda *a, **k: sorts.append(1) or unique(*a, **k))
    rng = np.random.default_rng(3)
    cells = rng.choice(LEARNED_CELLS, 40, replace=False)
    keys = (rng.choice(cells, 5000) * LEARNED_GROUPS
            + rng.integers(0, LEARNED_GROUPS, 5000))
    w = rng.lognormal(0, 3, 5000)           # many decades: the order of additions shows
    out, counts, (sums,) = learned.sums_by_key(keys, w)
    assert len(sorts) == (0 if dense else 1)
    expect = {}
    for k, x in zip(keys.tolist(), w.tolist()):
        expect[k] = expect.get(k, 0.0) + x
    assert out.tolist() == sorted(expect)
    assert counts.tolist() == [int(np.sum(keys == k)) for k in out]
    assert sums.tolist() == [expect[k] for k in out]      # exact: the same additions


def test_a_restored_state_is_the_same_state(ctx_factory, rooms):
    """state() then restore() gives back the sums, the table's rows and the pending records;
    a state whose keys are out of order is refused."""
    import pyopencl as cl
    from manylights.lights.learned import layout_of
    ctx = ctx_factory()
    opts = RenderOptions("learned")
    r = DeviceScene(rooms).renderer(opts)
    st = render(rooms, opts, spp=3, seed=1, renderer=r).accumulator.learned
    assert st["sum_keys"].size and st["pending_codes"].size and st["table_cells"].size
    b = learner.Learner(ctx, cl.CommandQueue(ctx), layout_of(rooms), per_sample=1)
    b.restore(st)
    again = b.state()
    assert set(again) == set(st)
    for k in st:
        assert np.array_equal(again[k], st[k]), k
    bad = dict(st, sum_keys=st["sum_keys"][::-1].copy())
    with pytest.raises(ValueError, match="sorted"):
        b.restore(bad)


def _render(scene, options, **kw):
    r = DeviceScene(scene).renderer(options)
    res = render(scene, options, spp=LEARNED_UNTIL + 3, seed=7, renderer=r, pass_size=3, **kw)
    return res, res.accumulator.learned


def _same(a, b):
    (ra, sa), (rb, sb) = a, b
    assert np.array_equal(ra.mean, rb.mean) and np.array_equal(ra.variance, rb.variance)
    for k in sa:
        assert np.array_equal(sa[k], sb[k]), k


@pytest.mark.parametrize("device_sums", [True, False])
def test_records_that_do_not_fit_are_counted_when_rendered_again(rooms, monkeypatch,
                                                                 device_sums):
    """An unbounded path with room for one record a sample: nearly every work-item renders
    again, and the counts, the tables and the image are those of a share that fits."""
    opts = RenderOptions("learned", integrator="path", max_depth=-1)
    whole = _render(rooms, opts, device_sums=device_sums)
    assert whole[1]["sum_trials"].sum() > 0
    monkeypatch.setattr(learner, "outcomes_per_sample", lambda *a: 1)
    tight = _render(rooms, opts, device_sums=device_sums)
    assert tight[0].metadata["learned_rendered_again"] > rooms.sensor.width
    _same(whole, tight)


def test_launches_split_by_the_record_budget_count_the_same(rooms, monkeypatch):
    """Records for 100 work-items a launch (a pass in many launches): the same counts."""
    opts = RenderOptions("learned", shadow_rays=2)
    whole = _render(rooms, opts)
    monkeypatch.setattr(learner, "RECORD_BUDGET_BYTES", 4 * 100 * 3 * 2)
    split = _render(rooms, opts)
    _same(whole, split)
    assert split[0].metadata["learned_bytes"] < whole[0].metadata["learned_bytes"]


@pytest.mark.parametrize("kw", [dict(), dict(shadow_rays=3, mis=False),
                                dict(integrator="path", max_depth=4)])
def test_hits_are_the_shadow_rays_that_arrived(rooms, kw, monkeypatch):
    """Within the learning window every shadow ray comes from a next-event sample whose
    light is in the tree (every light of rooms is), and it arrived exactly when that sample
    has a value: the hits counted from the records are the kernel's own count of free shadow
    rays, and the trials at least the shadow rays."""
    monkeypatch.setattr(learned, "PRIME_STRIDE", 0)     # its samples are not the image's
    opts = RenderOptions("learned", **kw)
    r = DeviceScene(rooms).renderer(opts)
    res = render(rooms, opts, spp=LEARNED_UNTIL, seed=2, renderer=r)
    t = r.last_learner.totals()
    free = res.metadata["shadow_rays"] - res.metadata["shadow_rays_blocked"]
    assert free > 0
    assert int(t.hits.sum()) == free
    assert int(t.trials.sum()) >= res.metadata["shadow_rays"]


def test_nothing_is_recorded_after_the_window(rooms):
    """Past LEARNED_UNTIL the launches have no records (NULL) and the sums stay (the
    window's last records summed when the last table was made)."""
    opts = RenderOptions("learned")
    r = DeviceScene(rooms).renderer(opts)
    render(rooms, opts, spp=LEARNED_UNTIL, seed=4, renderer=r)
    a = r.last_learner.totals()
    render(rooms, opts, spp=4 * LEARNED_UNTIL, seed=4, renderer=r)
    assert not r.last_learner.pending
    for x, y in zip(a.arrays(), r.last_learner.sums.arrays()):
        assert np.array_equal(x, y)
    assert r.last_learner._records is None        # the record buffer is freed


def test_moment_sums_are_the_estimates_and_the_tree_ratios(rooms, monkeypatch):
    """With direct lighting, one shadow ray, no MIS and the emitters hidden, a pixel's
    sample is its next-event estimate: at 1 spp the records' summed moments X^2 / r, r = 1,
    are the image's summed squared luminance. At sample 0 the tables are untrained (every factor 1), so each record's ratio
    of the tree's pmf to the pmf it was chosen with is 1 (to float32 rounding of the
    factor 255 / 255). Without the priming pass, whose samples are not the image's
    (test_priming_records_are_the_trees_samples_at_their_own_index)."""
    monkeypatch.setattr(learned, "PRIME_STRIDE", 0)
    opts = RenderOptions("learned", mis=False)
    r = DeviceScene(rooms).renderer(opts)
    res = render(rooms, opts, spp=1, seed=6, renderer=r)
    t = r.last_learner.totals()
    lum = res.mean.reshape(-1, 3) @ np.array([0.2126, 0.7152, 0.0722])
    assert lum.sum() > 0
    np.testing.assert_allclose(t.moments.sum(), (lum * lum).sum(), rtol=1e-5)
    np.testing.assert_allclose(t.ratios, t.trials, rtol=1e-5, atol=0)
    # Later samples are chosen by trained tables: their ratios differ from 1.
    render(rooms, opts, spp=LEARNED_UNTIL, seed=6, renderer=r)
    t8 = r.last_learner.totals()
    assert np.abs(t8.ratios - t8.trials).max() > 0.01 * t8.trials.max()


def test_priming_records_are_the_trees_samples_at_their_own_index(rooms, monkeypatch):
    """A new render's priming pass: one sample of every PRIME_STRIDE-th pixel at sample index
    PRIME_SAMPLE, chosen by the tree. Its records' estimates are those samples' luminance
    (direct, one shadow ray, no MIS, emitters hidden: a sample is its next-event estimate),
    as `tree` renders them, their ratios 1; the tables made from them are in use from
    sample 0."""
    opts = RenderOptions("learned", mis=False)
    r = DeviceScene(rooms).renderer(opts)
    primed = []
    prime = learner.Learner.prime
    monkeypatch.setattr(learner.Learner, "prime",
                        lambda self, n: (prime(self, n), primed.append(self.totals())))
    res = render(rooms, opts, spp=1, seed=6, renderer=r)
    (t,) = primed
    subset = r.all_pixels[::learned.PRIME_STRIDE]
    tree = DeviceScene(rooms).renderer(RenderOptions("tree", mis=False))
    lum = tree.run_pass(6, learned.PRIME_SAMPLE, 1, subset).samples.reshape(-1, 3) @ np.array(
        [0.2126, 0.7152, 0.0722])
    assert 0 < t.trials.sum() <= subset.size and lum.sum() > 0
    np.testing.assert_allclose(t.moments.sum(), (lum * lum).sum(), rtol=1e-5)
    np.testing.assert_allclose(t.ratios, t.trials, rtol=1e-5, atol=0)
    assert res.metadata["learned_updates"][0] == 0
    assert res.metadata["learned_primed_pixels"] == subset.size
    assert r.last_learner.updates[0].trained_cells > 0
    # They change the choice at sample 0: the same render without them differs.
    monkeypatch.setattr(learned, "PRIME_STRIDE", 0)
    plain = render(rooms, opts, spp=1, seed=6, renderer=DeviceScene(rooms).renderer(opts))
    assert not np.array_equal(plain.mean, res.mean)
    assert plain.metadata["learned_updates"] == []
