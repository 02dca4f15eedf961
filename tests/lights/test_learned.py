"""The learned estimator (manylights.lights.learned, cl/lights/learned.cl): the tree's cut
into groups, the tables made from counts, the learning schedule; on the device, an untrained
table is exactly the tree, a learned one changes the choice, and renders are unbiased and do
not depend on the pass size. (The sampler contract with a frozen random table is
tests/lights/test_light_samplers.py's, which covers every light sampler.)"""

import numpy as np
import pytest

from manylights.constants import (LEARNED_CELLS, LEARNED_FACTOR_MIN, LEARNED_FACTOR_ONE,
                                  LEARNED_LEVELS, LEARNED_NODES, LEARNED_UNTIL)
from manylights.lights import learned
from manylights.lights.tree import build_light_tree
from manylights.renderer.loop import render
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene
from manylights.scene.model import LIGHT_PARALLELOGRAM, Lights

from samplers import SamplerHarness
from small_scenes import small_rooms


def random_lights(n, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-5, 5, (n, 3))
    e1 = np.tile([0.1, 0.0, 0.0], (n, 1))
    e2 = np.tile([0.0, 0.0, 0.1], (n, 1))
    return Lights(type=np.full(n, LIGHT_PARALLELOGRAM, np.int32), p=p, e1=e1, e2=e2,
                  emission=rng.uniform(0.1, 10, (n, 3)))


@pytest.mark.parametrize("n", [1, 2, 3, 7, 100, 1000, 5000])
def test_cut_partitions_the_lights(n):
    tree = build_light_tree(random_lights(n, seed=n))
    lay = learned.build_layout(tree, [-5, -5, -5], [5, 5, 5])
    is_leaf, child = tree.is_leaf, tree.child
    depths = learned.node_depths(tree)
    assert 1 <= lay.num_groups <= learned.MAX_GROUPS
    assert lay.num_nodes <= LEARNED_NODES
    # The table's nodes are the first ones, those down to the cut.
    assert np.all(depths[:lay.num_nodes] <= lay.cut_depth)
    assert np.all(depths[lay.num_nodes:] > lay.cut_depth)
    # Every light in the tree in exactly one group, found below the group's node.
    in_tree = tree.in_tree
    assert np.all(lay.light_group[in_tree] >= 0) and np.all(lay.light_group[~in_tree] == -1)
    for light in np.flatnonzero(in_tree)[:200]:
        x, d = 0, 0
        while not is_leaf[x] and d < lay.cut_depth:
            x = int(child[x]) + int((int(tree.trails[light]) >> d) & 1)
            d += 1
        assert lay.group_node[lay.light_group[light]] == x
    # node_groups: the root has every group, a group node itself only, and an interior
    # node its two children's.
    assert lay.node_groups[0].all()
    for g, x in enumerate(lay.group_node):
        assert lay.node_groups[x].sum() == 1 and lay.node_groups[x, g]
    for x in range(lay.num_nodes):
        if not is_leaf[x] and depths[x] < lay.cut_depth:
            c = int(child[x])
            assert np.array_equal(lay.node_groups[x], lay.node_groups[c] | lay.node_groups[c + 1])


def reference_tables(values, ratios, lay):
    """make_tables written out over dense (cells, groups) sums: each level's cells the
    finest's >> 3 per level, every node's sums a product with node_groups, the prior the
    cell's mean at the coarsest level and the parent's estimate below it."""
    g = lay.num_groups
    below = lay.node_groups.astype(np.float64)
    cells = np.arange(values.shape[0])
    est = None
    for level in range(LEARNED_LEVELS - 1, -1, -1):
        v = np.zeros((values.shape[0] >> 3 * level, g))
        r = np.zeros_like(v)
        np.add.at(v, cells >> 3 * level, values[:, :g])
        np.add.at(r, cells >> 3 * level, ratios[:, :g])
        c, p = v @ below.T, r @ below.T                   # (cells at this level, nodes)
        with np.errstate(invalid="ignore", divide="ignore"):
            prior = (np.where(p[:, :1] > 0, c[:, :1] / p[:, :1], 0) if est is None
                     else est[np.arange(v.shape[0]) >> 3])
        est = (c + learned.PRIOR_SAMPLES * prior) / (p + learned.PRIOR_SAMPLES)
    return est


def test_tables_from_sums():
    """The factors from the sums of the records' moments and pmf ratios: a_x = (S_x +
    prior m) / (P_x + prior), m the parent cell's a_x (the cell's mean at the coarsest
    level); their square roots (learned.MOMENT 2) relative to the cell's largest, at least
    the floor."""
    tree = build_light_tree(random_lights(300, seed=3))
    lay = learned.build_layout(tree, [-5, -5, -5], [5, 5, 5])
    g = lay.num_groups
    cells = 8 ** LEARNED_LEVELS
    values = np.zeros((cells, learned.MAX_GROUPS))
    ratios = np.zeros_like(values)
    ratios[1, :g] = 100                       # cell 1: every group tried, nothing arrived
    values[2, :g], ratios[2, :g] = 50.0, 100  # cell 2: every group alike
    values[3, 0], ratios[3, 0] = 90.0, 9.0    # cell 3: group 0 brings 10 a sample,
    values[3, 1:g], ratios[3, 1:g] = 1.0, 10.0  # the others 0.1
    ratios[cells - 1, :g] = 5                 # a cell far from them: nothing arrived
    keys = np.flatnonzero((values != 0) | (ratios != 0))
    got_cells, rows = learned.make_tables(keys, values.ravel()[keys], ratios.ravel()[keys], lay)
    # Rows for the cells with samples whose parents got light; the last cell's got none.
    assert list(got_cells) == [1, 2, 3] and rows.dtype == np.uint8
    assert rows.shape == (3, LEARNED_NODES)
    t = {c: learned.cell_factors(got_cells, rows, c) for c in (0, 1, 2, 3, cells - 1)}
    # Past the layout's nodes, in an untried cell and in one whose parents got no light: a
    # factor 1.
    assert np.all(rows[:, lay.num_nodes:] == LEARNED_FACTOR_ONE)
    assert np.all(t[0] == LEARNED_FACTOR_ONE) and np.all(t[cells - 1] == LEARNED_FACTOR_ONE)
    a = reference_tables(values, ratios, lay)
    f = np.sqrt(a) if learned.MOMENT == 2 else a
    for cell in (1, 2, 3):
        want = np.clip(np.rint(f[cell] / f[cell].max() * LEARNED_FACTOR_ONE),
                       LEARNED_FACTOR_MIN, LEARNED_FACTOR_ONE)
        np.testing.assert_array_equal(t[cell][:lay.num_nodes], want)
    # Group 0's node, which brings 100 times the others' light a sample, has the largest
    # factor in cell 3; a node without group 0 below it a much smaller one. Cell 1, which
    # got nothing, has its parent's ranking: group 0 first as well.
    x = lay.group_node[0]
    others = np.flatnonzero(~lay.node_groups[:, 0])
    assert others.size
    for cell in (1, 3):
        assert t[cell][x] == LEARNED_FACTOR_ONE
        assert np.all(t[cell][others] < (LEARNED_FACTOR_ONE // 2 if cell == 3 else
                                         LEARNED_FACTOR_ONE))


def test_rows_past_the_cap_go_to_the_cells_sampled_most(monkeypatch):
    """With more cells than LEARNED_ROWS, the cells the tree would have sampled most (largest
    sum of ratios) keep their rows, the same rows as without the cap; the others have none
    (the tree's own weights)."""
    tree = build_light_tree(random_lights(300, seed=3))
    lay = learned.build_layout(tree, [-5, -5, -5], [5, 5, 5])
    g = lay.num_groups
    values = np.zeros((8 ** LEARNED_LEVELS, learned.MAX_GROUPS))
    ratios = np.zeros_like(values)
    for cell, n in ((1, 30.0), (2, 10.0), (9, 20.0)):
        values[cell, :g] = np.linspace(1, 2, g) * cell
        ratios[cell, :g] = n
    keys = np.flatnonzero(ratios != 0)
    args = (keys, values.ravel()[keys], ratios.ravel()[keys], lay)
    all_cells, all_rows = learned.make_tables(*args)
    assert list(all_cells) == [1, 2, 9]
    monkeypatch.setattr(learned, "MAX_ROWS", 2)
    cells, rows = learned.make_tables(*args)
    assert list(cells) == [1, 9]
    np.testing.assert_array_equal(rows, all_rows[[0, 2]])


def test_table_buffers_give_each_cell_its_row():
    cells = np.array([5, 9])
    rows = np.array([[1] * LEARNED_NODES, [2] * LEARNED_NODES], np.uint8)
    row_of, table = learned.table_buffers(cells, rows)
    assert row_of.shape == (LEARNED_CELLS,) and row_of[5] == 1 and row_of[9] == 2
    assert np.count_nonzero(row_of) == 2
    assert np.all(table[0] == LEARNED_FACTOR_ONE) and np.array_equal(table[1:], rows)
    for c in (0, 5, 9, LEARNED_CELLS - 1):
        np.testing.assert_array_equal(table[row_of[c]], learned.cell_factors(cells, rows, c))


def test_schedule_cuts_passes_at_powers_of_two_until_learning_stops():
    assert learned.learning_boundaries(1) == []
    assert learned.learning_boundaries(9) == [1, 2, 4, 8]
    assert learned.learning_boundaries(10**6)[-1] == LEARNED_UNTIL
    assert LEARNED_UNTIL == 8   # the cases below are written for it
    assert learned.split_at_boundaries(0, 10) == [(0, 1), (1, 1), (2, 2), (4, 4), (8, 2)]
    assert learned.split_at_boundaries(6, 20) == [(6, 2), (8, 18)]
    assert learned.split_at_boundaries(LEARNED_UNTIL, 1000) == [(LEARNED_UNTIL, 1000)]
    for s0 in range(70):
        for k in range(1, 70):
            pieces = learned.split_at_boundaries(s0, k)
            assert sum(c for _, c in pieces) == k and pieces[0][0] == s0
            for a, c in pieces:       # no piece spans a power of two below LEARNED_UNTIL
                for b in learned.learning_boundaries(10**6):
                    assert not (a < b < a + c)


def _light_scene(lights):
    from manylights.scene.model import Scene, Sensor
    return Scene(path=None, sensor=Sensor(np.eye(4), 40.0, "x", 4, 4, 1), lights=lights)


def test_untrained_is_the_tree_and_a_learned_table_changes_the_pmf(ctx_factory):
    ctx = ctx_factory()
    scene = _light_scene(random_lights(200, seed=5))
    rng = np.random.default_rng(2)
    pts = np.concatenate([rng.uniform(-4, 4, (16, 3)), np.tile([0, 1.0, 0], (16, 1)),
                          np.full((16, 3), 0.5)], axis=1)
    tree = SamplerHarness(ctx, scene, "tree").pmfs(pts)
    h = SamplerHarness(ctx, scene, "learned")
    h.set_learned_table(np.full((1, LEARNED_NODES), LEARNED_FACTOR_ONE, np.uint8))
    assert np.array_equal(h.pmfs(pts), tree)          # bit for bit: factors of exactly 1
    h.set_learned_table(rng.integers(LEARNED_FACTOR_MIN, LEARNED_FACTOR_ONE + 1,
                                     (64, LEARNED_NODES), dtype=np.uint8),
                        rng.integers(0, 64, LEARNED_CELLS, dtype=np.int32))
    steered = h.pmfs(pts)
    assert np.all((steered > 0) == (tree > 0))        # the same support
    np.testing.assert_allclose(steered.sum(axis=1), 1.0, atol=1e-5)
    assert np.abs(steered - tree).max() > 0.05        # and a different choice


@pytest.fixture(scope="module")
def rooms():
    return small_rooms(64, 48)


def test_image_does_not_depend_on_the_pass_size(rooms):
    ds = DeviceScene(rooms)
    r = ds.renderer(RenderOptions("learned"))
    a = render(rooms, r.options, spp=40, seed=3, renderer=r, pass_size=40)
    b = render(rooms, r.options, spp=40, seed=3, renderer=r, pass_size=3)
    c = render(rooms, r.options, spp=40, seed=3, renderer=r, pass_size=7, device_sums=False)
    for x in (b, c):
        assert np.array_equal(a.mean, x.mean) and np.array_equal(a.variance, x.variance)
    assert a.metadata["learned_updates"] == [0] + learned.learning_boundaries(40)
    # The first 16 samples of 40 are the image of a 16-spp render: learning is a function of
    # the sample index only.
    d = render(rooms, r.options, spp=16, seed=3, renderer=r, pass_size=5)
    e = render(rooms, r.options, spp=16, seed=3, renderer=r, pass_size=16)
    assert np.array_equal(d.mean, e.mean)


def test_learning_sends_more_shadow_rays_to_lights_that_arrive(rooms):
    """The visible share (shadow rays that reach their light) of learned against tree at
    equal samples: learning switched off (every factor 1) would give tree's share exactly."""
    ds = DeviceScene(rooms)
    share = {}
    for est in ("tree", "learned"):
        r = ds.renderer(RenderOptions(est))
        res = render(rooms, r.options, spp=64, seed=1, renderer=r)
        share[est] = res.metadata["visible_share"]
    assert share["learned"] > share["tree"] + 0.05, share


def test_learned_agrees_with_all(rooms):
    """Whole-image mean of learned against `all` (N shadow rays a sample: low variance), per
    channel: |z| < 3.29 (two-sided 0.001). The relative standard error is asserted below 1 %,
    so a 4.5 % bias would be found with probability >= 0.99."""
    ds = DeviceScene(rooms)
    res = {}
    for est, spp in (("all", 32), ("learned", 256)):
        r = ds.renderer(RenderOptions(est, mis=True))
        res[est] = render(rooms, r.options, spp=spp, seed=11, renderer=r)
    for c in range(3):
        m = {k: v.mean[..., c].mean() for k, v in res.items()}
        se = {k: np.sqrt(v.variance[..., c].sum()) / v.mean[..., c].size for k, v in res.items()}
        s = np.hypot(se["all"], se["learned"])
        assert s / m["all"] < 0.01
        assert abs(m["learned"] - m["all"]) / s < 3.29, (c, m, s)


def test_resumed_render_is_the_uninterrupted_one(rooms, tmp_path):
    """Stopped after a few passes inside the learning window, its state written with the
    accumulators and read back, then resumed: bit for bit the render that never stopped."""
    from manylights.errors import ManylightsError
    from manylights.renderer.accumulate import Accumulator
    from manylights.renderer.output import read_accumulators, write_accumulators
    ds = DeviceScene(rooms)
    r = ds.renderer(RenderOptions("learned"))
    whole = render(rooms, r.options, spp=24, seed=5, renderer=r, pass_size=3)
    calls = []
    part = render(rooms, r.options, spp=24, seed=5, renderer=r, pass_size=3,
                  should_stop=lambda: calls.append(1) or len(calls) >= 2)
    assert part.partial and 0 < part.metadata["spp"] < learned.LEARNED_UNTIL
    path = tmp_path / "part.resume.npz"
    write_accumulators(path, part.accumulator, {"next_sample": part.metadata["spp"]})
    acc, record = read_accumulators(path)
    assert acc.learned is not None
    done = render(rooms, r.options, spp=24, seed=5, renderer=r, pass_size=5,
                  accumulator=acc, start_sample=record["next_sample"])
    assert np.array_equal(done.mean, whole.mean) and np.array_equal(done.variance, whole.variance)
    # Without the learned state a resume is refused, not silently different.
    with pytest.raises(ManylightsError, match="learned state"):
        render(rooms, r.options, spp=24, accumulator=Accumulator(acc.num_pixels), start_sample=6)
