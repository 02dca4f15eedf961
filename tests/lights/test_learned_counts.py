"""The learned estimator's counting of its learning window's outcomes (manylights.lights.
learner): records the host adds up, the same counts however the work-items' records are
split into launches or rendered again when they do not fit, and counts that agree with the
kernel's own shadow-ray counters."""

import numpy as np
import pytest

from manylights.constants import LEARNED_CELLS, LEARNED_GROUPS, LEARNED_UNTIL
from manylights.lights import learner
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


def test_count_records_counts_only_the_used_slots():
    records = np.array([[7, 7, 3], [1, 0, 0], [5, 9, 9]], np.uint32)
    used = np.array([2, 1, 0])
    c = learner.count_records(records, used)
    assert c.shape == (learner.CODES,) and c.dtype == np.int64
    assert c[7] == 2 and c[1] == 1 and c.sum() == 3


def test_counts_are_uint32_and_restore_keeps_them(ctx_factory, rooms):
    """trials and hits from the code counts, wrapping past 2^32 as the device's uint32 did,
    and a state restored gives back the same trials and hits."""
    import pyopencl as cl
    from manylights.lights.learned import layout_of
    ctx = ctx_factory()
    lay = layout_of(rooms)
    a = learner.Learner(ctx, cl.CommandQueue(ctx), lay, per_sample=1)
    code = (3 * LEARNED_GROUPS + 2) * 2
    a.counts[code] = 2**32 + 5           # misses of (cell 3, group 2)
    a.counts[code + 1] = 7               # hits
    assert a.trials[3, 2] == 12 and a.hits[3, 2] == 7
    assert a.trials.shape == a.hits.shape == (LEARNED_CELLS, LEARNED_GROUPS)
    b = learner.Learner(ctx, cl.CommandQueue(ctx), lay, per_sample=1)
    b.restore(a.state())
    assert np.array_equal(b.trials, a.trials) and np.array_equal(b.hits, a.hits)


def _render(scene, options, **kw):
    r = DeviceScene(scene).renderer(options)
    res = render(scene, options, spp=LEARNED_UNTIL + 3, seed=7, renderer=r, pass_size=3, **kw)
    return res, res.accumulator.learned


def _same(a, b):
    (ra, sa), (rb, sb) = a, b
    assert np.array_equal(ra.mean, rb.mean) and np.array_equal(ra.variance, rb.variance)
    for k in ("table", "trials", "hits", "made_at"):
        assert np.array_equal(sa[k], sb[k]), k


@pytest.mark.parametrize("device_sums", [True, False])
def test_records_that_do_not_fit_are_counted_when_rendered_again(rooms, monkeypatch,
                                                                 device_sums):
    """An unbounded path with room for one record a sample: nearly every work-item renders
    again, and the counts, the tables and the image are those of a share that fits."""
    opts = RenderOptions("learned", integrator="path", max_depth=-1)
    whole = _render(rooms, opts, device_sums=device_sums)
    assert whole[1]["trials"].sum() > 0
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
def test_hits_are_the_shadow_rays_that_arrived(rooms, kw):
    """Within the learning window every shadow ray comes from a next-event sample whose
    light is in the tree (every light of rooms is), and it arrived exactly when that sample
    has a value: the hits counted from the records are the kernel's own count of free shadow
    rays, and the trials at least the shadow rays."""
    opts = RenderOptions("learned", **kw)
    r = DeviceScene(rooms).renderer(opts)
    res = render(rooms, opts, spp=LEARNED_UNTIL, seed=2, renderer=r)
    st = res.accumulator.learned
    free = res.metadata["shadow_rays"] - res.metadata["shadow_rays_blocked"]
    assert free > 0
    assert int(st["hits"].sum(dtype=np.int64)) == free
    assert int(st["trials"].sum(dtype=np.int64)) >= res.metadata["shadow_rays"]


def test_nothing_is_recorded_after_the_window(rooms):
    """Past LEARNED_UNTIL the launches have no records (NULL) and the counts stay."""
    opts = RenderOptions("learned")
    r = DeviceScene(rooms).renderer(opts)
    a = render(rooms, opts, spp=LEARNED_UNTIL, seed=4, renderer=r).accumulator.learned
    b = render(rooms, opts, spp=4 * LEARNED_UNTIL, seed=4, renderer=r).accumulator.learned
    assert np.array_equal(a["trials"], b["trials"]) and np.array_equal(a["hits"], b["hits"])
    assert r.last_learner._records is None        # the record buffer is freed


def test_value_sums_are_the_estimates_and_the_tree_ratios(rooms):
    """With direct lighting, one shadow ray, no MIS and the emitters hidden, a pixel's
    sample is its next-event estimate: the records' summed estimates are the image's summed
    luminance. At sample 0 the tables are untrained (every factor 1), so each record's ratio
    of the tree's pmf to the pmf it was chosen with is 1 (to float32 rounding of the
    factor 255 / 255)."""
    opts = RenderOptions("learned", mis=False)
    r = DeviceScene(rooms).renderer(opts)
    res = render(rooms, opts, spp=1, seed=6, renderer=r)
    st = res.accumulator.learned
    lum = res.mean.reshape(-1, 3) @ np.array([0.2126, 0.7152, 0.0722])
    assert lum.sum() > 0
    values, ratios = summed(st)
    np.testing.assert_allclose(values.sum(), lum.sum(), rtol=1e-5)
    trials = st["trials"].astype(np.float64).ravel()
    np.testing.assert_allclose(ratios, trials, rtol=1e-5, atol=0)
    # Later samples are chosen by trained tables: their ratios differ from 1.
    res8 = render(rooms, opts, spp=LEARNED_UNTIL, seed=6, renderer=r)
    st8 = res8.accumulator.learned
    t8 = st8["trials"].astype(np.float64).ravel()
    assert np.abs(summed(st8)[1] - t8).max() > 0.01 * t8.max()


def summed(state):
    """A learned state's value and ratio sums per (cell, group), its window's pending
    records included."""
    v, r = learner.sum_values(state["pending_items"], state["pending_codes"],
                              state["pending_values"])
    return state["value_sums"].ravel() + v, state["ratio_sums"].ravel() + r
