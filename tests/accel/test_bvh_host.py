"""Tests of the host BVH builder (manylights.accel.bvh): layout invariants, traversal against brute
force, degenerate inputs, and SAH quality against simple reference trees."""

import numpy as np
import pytest

from manylights.accel.bvh import (BVH_NODE_DTYPE, MAX_LEAF_CAP, STACK_SIZE, build_bvh, intersect_brute,
                            sah_cost, traverse_closest)


# --- scenes ----------------------------------------------------------------------------------

def uniform_soup(rng, n, size=0.02):
    """n small random triangles with centres uniform in the unit cube."""
    return (rng.random((n, 1, 3)) + size * rng.standard_normal((n, 3, 3))).astype(np.float32)


def clustered_soup(rng, n, clusters=12):
    """Tight clusters of small triangles plus a few large ones spanning the scene."""
    centre = rng.random((clusters, 3))[rng.integers(0, clusters, n)]
    spread = 0.03 * rng.random((n, 1, 1))
    tri = centre[:, None] + spread * rng.standard_normal((n, 1, 3)) \
        + 0.003 * rng.standard_normal((n, 3, 3))
    big = rng.random((n // 100, 3, 3))
    return np.concatenate([tri, big]).astype(np.float32)


def grid_mesh(k, z=None):
    """A k x k heightfield of 2 k^2 triangles over the unit square (flat if z is None)."""
    x, y = np.meshgrid(np.linspace(0, 1, k + 1), np.linspace(0, 1, k + 1), indexing='ij')
    h = np.zeros_like(x) if z is None else z(x, y)
    p = np.stack([x, y, h], axis=-1)
    a, b, c, d = p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]
    tri = np.concatenate([np.stack([a, b, c], -2), np.stack([a, c, d], -2)])
    return tri.reshape(-1, 3, 3).astype(np.float32)


def random_rays(rng, tri, n):
    """Rays from around the scene's box toward random points inside it."""
    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    ext = np.maximum(hi - lo, 1e-3)
    o = lo - 0.5 * ext + 2 * ext * rng.random((n, 3))
    d = lo + ext * rng.random((n, 3)) - o
    return o, d


# --- checks ----------------------------------------------------------------------------------

def check_structure(bvh, tri, max_leaf=MAX_LEAF_CAP):
    """The layout invariants the kernel relies on."""
    nodes, T = bvh.nodes, tri.shape[0]
    assert nodes.dtype == BVH_NODE_DTYPE and nodes.dtype.itemsize == 32
    assert bvh.order.dtype == np.int32 and bvh.order.shape == (T,)
    assert np.array_equal(np.sort(bvh.order), np.arange(T))          # a permutation
    first, count = nodes['first'].astype(np.int64), nodes['count'].astype(np.int64)
    bmin, bmax = nodes['bmin'], nodes['bmax']
    leaf = count > 0
    inner = np.flatnonzero(~leaf)

    # Every node but the root is the child of exactly one interior node; children adjacent.
    children = np.concatenate([first[inner], first[inner] + 1])
    assert np.array_equal(np.sort(np.concatenate([[0], children])), np.arange(nodes.size))
    assert (first[inner] > inner).all()

    # The leaves' triangle ranges tile the reordered array: each triangle in exactly one leaf.
    lf = np.flatnonzero(leaf)
    lf = lf[np.argsort(first[lf])]
    assert np.array_equal(first[lf], np.concatenate([[0], np.cumsum(count[lf])[:-1]]))
    assert count[lf].sum() == T
    assert count.max() <= max_leaf

    # Leaf boxes are the exact float32 bounds of their triangles; children inside parents.
    rt = tri[bvh.order].astype(np.float32)
    starts = first[lf]
    assert np.array_equal(bmin[lf], np.minimum.reduceat(rt.min(axis=1), starts))
    assert np.array_equal(bmax[lf], np.maximum.reduceat(rt.max(axis=1), starts))
    for c in (first[inner], first[inner] + 1):
        assert (bmin[c] >= bmin[inner]).all() and (bmax[c] <= bmax[inner]).all()

    # Depth: children have larger indices than their parent, so one pass in index order works.
    depth = np.zeros(nodes.size, np.int64)
    for i in inner:   # small trees only
        depth[first[i]] = depth[first[i] + 1] = depth[i] + 1
    assert bvh.depth == depth.max() < STACK_SIZE
    assert bvh.sah_cost == pytest.approx(sah_cost(nodes))


def check_traversal(bvh, tri, o, d, tmin=0.0, tmax=np.inf):
    """The Python traversal of the node array finds the brute-force closest hit."""
    t_ref, i_ref = intersect_brute(tri, o, d, tmin, tmax)
    rt = tri[bvh.order]
    for r in range(o.shape[0]):
        t, i = traverse_closest(bvh, rt, o[r], d[r], tmin, tmax)
        if not np.isfinite(t_ref[r]):
            assert i == -1 and t == np.inf
            continue
        assert i >= 0 and abs(t - t_ref[r]) <= 1e-5 * abs(t_ref[r]), r
        # The same triangle, unless two triangles are hit at the same distance.
        assert bvh.order[i] == i_ref[r] or t == pytest.approx(t_ref[r], rel=1e-12)
    return np.isfinite(t_ref).mean()


# --- tests -----------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["uniform", "clustered"])
def test_soup_structure_and_traversal(kind):
    rng = np.random.default_rng(7)
    tri = uniform_soup(rng, 3000) if kind == "uniform" else clustered_soup(rng, 3000)
    bvh = build_bvh(tri)
    check_structure(bvh, tri)
    o, d = random_rays(rng, tri, 300)
    assert check_traversal(bvh, tri, o, d) > 0.5     # most rays hit: the test has teeth
    # Finite ray segments and a tmin that skips the first hits (shadow-ray-like intervals).
    check_traversal(bvh, tri, o[:100], d[:100], 0.3, 0.9)


def test_flat_grid():
    """All triangles (and centroids) in the plane z = 0: boxes of zero thickness."""
    rng = np.random.default_rng(3)
    tri = grid_mesh(30)
    bvh = build_bvh(tri)
    check_structure(bvh, tri)
    o = np.column_stack([rng.random((200, 2)), 1 + rng.random(200)])
    d = np.column_stack([rng.random((200, 2)), np.zeros(200)]) - o
    assert check_traversal(bvh, tri, o, d) == 1.0


def test_centroids_on_one_plane():
    """Tilted triangles whose box centres all have z = 0.5."""
    rng = np.random.default_rng(4)
    tri = uniform_soup(rng, 1500, size=0.05)
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    tri[:, :, 2] += 0.5 - 0.5 * (lo[:, None, 2] + hi[:, None, 2])
    tri = tri.astype(np.float32)
    bvh = build_bvh(tri)
    check_structure(bvh, tri)
    # Measured 0.71 of the rays hit: the comparison with brute force is not vacuous.
    assert check_traversal(bvh, tri, *random_rays(rng, tri, 200)) > 0.5


def test_one_triangle():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32)
    bvh = build_bvh(tri)
    check_structure(bvh, tri)
    assert bvh.nodes.size == 1 and bvh.nodes['count'][0] == 1 and bvh.depth == 0
    assert not bvh.empty
    assert traverse_closest(bvh, tri, [0.25, 0.25, 1], [0, 0, -1]) == (1.0, 0)
    assert traverse_closest(bvh, tri, [0.75, 0.75, 1], [0, 0, -1]) == (np.inf, -1)


def test_identical_triangles():
    """No plane separates identical centroids: split by halves, leaves of at most 16."""
    tri = np.repeat(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0.5]]], np.float32), 1000, axis=0)
    bvh = build_bvh(tri)
    check_structure(bvh, tri)
    rng = np.random.default_rng(5)
    o, d = random_rays(rng, tri, 50)
    assert check_traversal(bvh, tri, o, d) > 0


def test_no_triangles():
    bvh = build_bvh(np.zeros((0, 3, 3), np.float32))
    assert bvh.empty and bvh.nodes.shape == (1,) and bvh.order.shape == (0,)
    n = bvh.nodes[0]
    assert n['count'] == 0 and n['first'] == 0
    assert (n['bmin'] == np.inf).all() and (n['bmax'] == -np.inf).all()
    assert bvh.depth == 0 and bvh.sah_cost == 0.0
    assert traverse_closest(bvh, np.zeros((0, 3, 3)), [0, 0, 0], [0, 0, 1]) == (np.inf, -1)
    t, i = intersect_brute(np.zeros((0, 3, 3)), np.zeros((2, 3)), np.ones((2, 3)))
    assert (t == np.inf).all() and (i == -1).all()


def test_depth_budget(monkeypatch):
    """Triangles at scales from 2^-120 to 2^126: binned SAH peels off one octave-ish group per
    level and would go 77 levels deep; the depth budget switches to median splits in time."""
    rng = np.random.default_rng(10)
    j = np.repeat(np.arange(-120, 126), 4)
    x = 2.0 ** (j + rng.random(j.size))
    tri = np.zeros((j.size, 3, 3))
    tri[:, :, 0] = x[:, None] * np.array([1.0, 1.001, 1.0])
    tri[:, 1, 1] = tri[:, 2, 2] = 0.001 * x
    tri = tri.astype(np.float32)
    bvh = build_bvh(tri)
    check_structure(bvh, tri)
    # Rays aimed at the centroids of random triangles, at every scale.
    pick = rng.choice(tri.shape[0], 60, replace=False)
    target = tri[pick].astype(np.float64).mean(axis=1)
    o = target + np.array([0.0, 1.0, 0.5]) * x[pick, None]   # the normals are (1, -1, 0)
    assert check_traversal(bvh, tri, o, target - o) == 1.0

    import manylights.accel.bvh as bvh_module
    monkeypatch.setattr(bvh_module, "_DEPTH_LIMIT", 10 ** 6)   # no budget: too deep
    with pytest.raises(RuntimeError, match="depth"):
        build_bvh(tri)


@pytest.mark.parametrize("max_leaf_size", [1, 8, 32])
def test_leaf_size_parameter(max_leaf_size):
    rng = np.random.default_rng(6)
    tri = clustered_soup(rng, 800)
    bvh = build_bvh(tri, max_leaf_size=max_leaf_size, bins=8)
    check_structure(bvh, tri, max_leaf=max(MAX_LEAF_CAP, max_leaf_size))
    # Measured: half the rays hit (clusters leave much of the box empty).
    assert check_traversal(bvh, tri, *random_rays(rng, tri, 50)) >= 0.4


def test_float64_input_same_tree_as_float32():
    rng = np.random.default_rng(8)
    tri64 = rng.random((500, 1, 3)) + 0.05 * rng.standard_normal((500, 3, 3))
    b64 = build_bvh(tri64)
    b32 = build_bvh(tri64.astype(np.float32))
    assert np.array_equal(b64.nodes, b32.nodes) and np.array_equal(b64.order, b32.order)
    check_structure(b64, tri64.astype(np.float32))


def test_bad_input():
    with pytest.raises(ValueError):
        build_bvh(np.zeros((4, 3)))
    with pytest.raises(ValueError):
        build_bvh(np.full((2, 3, 3), np.nan))
    with pytest.raises(ValueError):
        build_bvh(np.full((2, 3, 3), 1e39))           # finite in float64, inf in float32
    with pytest.raises(ValueError):
        build_bvh(np.array([[[-3e38] * 3] * 3, [[3e38] * 3] * 3]))   # extent overflows
    with pytest.raises(ValueError):
        build_bvh(np.zeros((2, 3, 3)), bins=1)


def test_scale_invariance():
    """Scaling the scene by a power of two scales every float exactly: the same tree."""
    rng = np.random.default_rng(11)
    tri = clustered_soup(rng, 2000)
    ref = build_bvh(tri)
    for e in (-100, 100):
        bvh = build_bvh(tri * np.float32(2.0 ** e))
        assert np.array_equal(bvh.order, ref.order)
        assert np.array_equal(bvh.nodes['first'], ref.nodes['first'])
        assert bvh.sah_cost == pytest.approx(ref.sah_cost, rel=1e-9)


def test_intersect_brute_known_hits():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                    [[0, 0, 2], [1, 0, 2], [0, 1, 2]]], np.float32)
    o = np.array([[0.2, 0.2, 5], [0.2, 0.2, -1], [0.9, 0.9, 5], [0.2, 0.2, 1]])
    d = np.array([[0, 0, -1], [0, 0, 2], [0, 0, -1], [0, 0, 1]])
    t, i = intersect_brute(tri, o, d, tmin=0.0, tmax=np.array([10, 10, 10, 0.5]))
    assert np.array_equal(i, [1, 0, -1, -1])
    assert np.allclose(t[:2], [3.0, 0.5]) and np.isinf(t[2:]).all()


def test_sah_cost_by_hand():
    """Two unit-cube leaves of 2 and 3 triangles side by side under a 2x1x1 root."""
    nodes = np.zeros(3, BVH_NODE_DTYPE)
    nodes[0] = ([0, 0, 0], 1, [2, 1, 1], 0)
    nodes[1] = ([0, 0, 0], 0, [1, 1, 1], 2)
    nodes[2] = ([1, 0, 0], 2, [2, 1, 1], 3)
    # Root half area 2 + 1 + 2 = 5, each cube 3: cost = 1 + (2 * 3 + 3 * 3) / 5.
    assert sah_cost(nodes) == pytest.approx(1 + 15 / 5)


# --- SAH quality against reference trees ------------------------------------------------------

def reference_tree(tri, leaf=4, method="median"):
    """A simple top-down tree in the same layout: 'median' splits at the centroid median of the
    widest centroid axis; 'random' splits a random order in halves (boxes overlap everywhere)."""
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    cen = 0.5 * (lo + hi)
    rows, order = [None], []
    work = [(0, np.random.default_rng(0).permutation(tri.shape[0]))]
    while work:
        i, idx = work.pop()
        bmin, bmax = lo[idx].min(axis=0), hi[idx].max(axis=0)
        if idx.size <= leaf:
            rows[i] = (bmin, len(order), bmax, idx.size)
            order.extend(idx)
            continue
        if method == "median":
            c = cen[idx]
            idx = idx[np.argsort(c[:, np.argmax(c.max(0) - c.min(0))], kind="stable")]
        half = idx.size // 2
        rows[i] = (bmin, len(rows), bmax, 0)
        work += [(len(rows), idx[:half]), (len(rows) + 1, idx[half:])]
        rows += [None, None]
    return np.array(rows, BVH_NODE_DTYPE)


def test_sah_quality():
    rng = np.random.default_rng(9)
    uni = uniform_soup(rng, 10000)
    clu = clustered_soup(rng, 10000)
    sah_uni, sah_clu = build_bvh(uni).sah_cost, build_bvh(clu).sah_cost
    # Measured (16 bins): uniform 98 (median 108, random order 4066); clustered 79 (median 125).
    assert sah_uni < 0.05 * sah_cost(reference_tree(uni, method="random"))
    assert sah_uni < 0.95 * sah_cost(reference_tree(uni))
    assert sah_clu < 0.75 * sah_cost(reference_tree(clu))
