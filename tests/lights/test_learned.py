"""The learned estimator's host side (manylights.lights.learned): the tree's cut into groups,
the fixed-point tables, the learning schedule."""

import numpy as np
import pytest

from manylights.lights import learned
from manylights.lights.tree import build_light_tree
from manylights.scene.model import LIGHT_PARALLELOGRAM, Lights


def random_lights(n, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-5, 5, (n, 3))
    e1 = np.tile([0.1, 0.0, 0.0], (n, 1))
    e2 = np.tile([0.0, 0.0, 0.1], (n, 1))
    return Lights(type=np.full(n, LIGHT_PARALLELOGRAM, np.int32), p=p, e1=e1, e2=e2,
                  emission=rng.uniform(0.1, 10, (n, 3)))


@pytest.mark.parametrize("n", [1, 2, 3, 7, 100, 1000, 5000])
@pytest.mark.parametrize("max_groups", [1, 4, 256])
def test_cut_partitions_the_lights(n, max_groups):
    tree = build_light_tree(random_lights(n, seed=n))
    lay = learned.build_layout(tree, [-5, -5, -5], [5, 5, 5], max_groups=max_groups, cells=64)
    assert lay.cut_depth % 2 == 0
    assert 1 <= lay.num_groups <= max(max_groups, 1)
    # Every light in exactly one group, each group's node an ancestor of its lights, found by
    # following the group's trail from the root.
    nodes = tree.nodes
    for g, (node, trail) in enumerate(zip(lay.group_node, lay.group_trail)):
        x = 0
        for d in range(lay.cut_depth):
            if nodes["is_leaf"][x]:
                break
            x = int(nodes["child"][x]) + int((int(trail) >> d) & 1)
        assert x == node
    assert np.all(lay.light_group[tree.in_tree] >= 0)
    counts = np.bincount(lay.light_group[tree.in_tree], minlength=lay.num_groups)
    assert np.all(counts >= 1)
    # The deepest even cut within the bound: the next even depth would exceed it (or the
    # tree ends there).
    depths = learned.node_depths(nodes)
    d2 = lay.cut_depth + 2
    leaf = nodes["is_leaf"] != 0
    if np.any(depths > lay.cut_depth):
        assert np.count_nonzero(depths == d2) + np.count_nonzero(leaf & (depths < d2)) > max_groups


def test_tables_are_exact_fixed_point_distributions():
    rng = np.random.default_rng(1)
    sums = rng.integers(0, 2**40, (50, 17)).astype(np.uint64)
    sums[rng.random(sums.shape) < 0.5] = 0
    sums[3] = 0                               # nothing seen
    sums[4, :] = 0
    sums[4, 5] = 1                            # one tiny group: it takes everything
    sums[5, 0] = 1                            # a tiny group beside large ones keeps >= 1 unit
    counts = np.full(50, 100)
    counts[6] = learned.MIN_CELL_SAMPLES - 1  # too few samples
    t = learned.make_tables(sums, counts)
    assert t.dtype == np.uint32 and t.shape == (50, 18)
    total = 1 << learned.TABLE_BITS
    q = learned.table_pmf(t)
    for c in range(50):
        if c in (3, 6):
            assert not t[c].any()
            continue
        assert t[c, 0] == 0 and t[c, -1] == total
        assert np.all(np.diff(t[c].astype(np.int64)) >= 0)
        # Positive sums get positive probability, zero sums none.
        assert np.all((q[c] > 0) == (sums[c] > 0))
        s = sums[c].astype(np.float64)
        np.testing.assert_allclose(q[c], s / s.sum(), atol=18 / total)
    assert q[4, 5] == 1.0


def test_schedule_cuts_passes_at_powers_of_two():
    assert learned.learning_boundaries(1) == []
    assert learned.learning_boundaries(9) == [1, 2, 4, 8]
    assert learned.split_at_boundaries(0, 1) == [(0, 1)]
    assert learned.split_at_boundaries(0, 10) == [(0, 1), (1, 1), (2, 2), (4, 4), (8, 2)]
    assert learned.split_at_boundaries(5, 2) == [(5, 2)]
    assert learned.split_at_boundaries(6, 20) == [(6, 2), (8, 8), (16, 10)]
    for s0 in range(40):
        for k in range(1, 40):
            pieces = learned.split_at_boundaries(s0, k)
            assert sum(c for _, c in pieces) == k and pieces[0][0] == s0
            for a, c in pieces:       # no piece spans a power of two
                assert (a + c - 1).bit_length() == a.bit_length() or a == 0 and c == 1
