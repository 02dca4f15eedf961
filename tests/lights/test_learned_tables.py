"""The learned estimator's tables made on the device (manylights.lights.learned_tables,
cl/lights/learned_tables.cl) are the host's (learned.make_tables) bit for bit, and a render
with either is the same image."""

import numpy as np
import pytest

from manylights.constants import LEARNED_CELLS, LEARNED_GROUPS
from manylights.lights import learned, learned_tables
from manylights.lights.learned_tables import DeviceTables
from manylights.lights.tree import build_light_tree
from manylights.renderer.loop import render
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene

from small_scenes import small_rooms
from test_learned import random_lights


def _device(ctx_factory):
    import pyopencl as cl
    ctx = ctx_factory()
    dev = DeviceTables.for_context(ctx, cl.CommandQueue(ctx))
    if dev is None:
        pytest.skip("the device has no doubles: the host makes the tables")
    return dev


def random_sums(lay, cells, seed):
    """Sums in `cells` random cells, each with records in a random share of the groups;
    a tenth of the cells got no light (estimates 0), some groups of the others none."""
    rng = np.random.default_rng(seed)
    cell = np.sort(rng.choice(LEARNED_CELLS, cells, replace=False))
    keys, values, ratios = [], [], []
    for c in cell:
        groups = np.flatnonzero(rng.random(lay.num_groups) < rng.uniform(0.02, 0.6))
        if groups.size == 0:
            groups = np.array([0])
        keys.append(c * LEARNED_GROUPS + groups)
        r = rng.exponential(1.0, groups.size) * rng.integers(1, 40, groups.size)
        v = r * rng.lognormal(0.0, 2.0, groups.size) * (rng.random(groups.size) < 0.7)
        if rng.random() < 0.1:
            v[:] = 0.0
        values.append(v)
        ratios.append(r)
    return np.concatenate(keys), np.concatenate(values), np.concatenate(ratios)


@pytest.mark.parametrize("lights, cells", [(1, 50), (2, 50), (300, 3000), (5000, 800)])
def test_device_tables_are_the_hosts(ctx_factory, monkeypatch, lights, cells):
    """Random sums in a few to thousands of cells, over layouts of 1 to 511 nodes, in
    launches of a few cells each: the same cells and the same rows as the host's."""
    dev = _device(ctx_factory)
    monkeypatch.setattr(learned_tables, "SCRATCH_BYTES", 16 * 512 * 37)
    lay = learned.build_layout(build_light_tree(random_lights(lights, seed=lights)),
                               [-5, -5, -5], [5, 5, 5])
    args = (*random_sums(lay, cells, seed=cells), lay)
    want_cells, want_rows = learned.make_tables(*args)
    got_cells, got_rows = learned.make_tables(*args, device=dev)
    assert want_cells.size > cells // 2            # most cells have rows: not a vacuous check
    np.testing.assert_array_equal(got_cells, want_cells)
    np.testing.assert_array_equal(got_rows, want_rows)


def test_device_tables_past_the_row_cap(ctx_factory, monkeypatch):
    """With more cells than LEARNED_ROWS, the device's rows are the host's for the same
    cells (those the tree would have sampled most)."""
    dev = _device(ctx_factory)
    monkeypatch.setattr(learned, "MAX_ROWS", 100)
    lay = learned.build_layout(build_light_tree(random_lights(300, seed=3)),
                               [-5, -5, -5], [5, 5, 5])
    args = (*random_sums(lay, 400, seed=1), lay)
    want_cells, want_rows = learned.make_tables(*args)
    got_cells, got_rows = learned.make_tables(*args, device=dev)
    assert want_cells.size <= 100
    np.testing.assert_array_equal(got_cells, want_cells)
    np.testing.assert_array_equal(got_rows, want_rows)


def test_a_render_with_the_hosts_tables_is_the_same_image(monkeypatch):
    """A learned render whose tables the host makes is the one whose tables the device
    makes, bit for bit (and the renderer does use the device where it can)."""
    scene = small_rooms(48, 36)
    opts = RenderOptions("learned")
    ds = DeviceScene(scene)
    r = ds.renderer(opts)
    if r._device_tables is None:
        pytest.skip("the device has no doubles: the host makes the tables")
    on_device = render(scene, opts, spp=6, seed=4, renderer=r).mean
    monkeypatch.setattr(DeviceTables, "for_context", classmethod(lambda cls, c, q: None))
    r = DeviceScene(scene).renderer(opts)
    assert r._device_tables is None
    on_host = render(scene, opts, spp=6, seed=4, renderer=r).mean
    assert np.array_equal(on_device, on_host)
