"""The light tree: host invariants of manylights.lights.tree.build_light_tree, and the `tree`
light sampler (cl/lights/tree.cl) on the device at random shading points: sampled
frequencies against the pmf (chi-square, cells pooled below 5 expected, Sidak-corrected over
the points), the pmf `sample` returns equals pmf(light) bit for bit, the pmf sums to 1, a light
that can contribute never has pmf 0 and a light of pmf 0 is never sampled; and the device's
node importance against the numpy reference."""

import math

import numpy as np
import pyopencl as cl
import pytest

import manylights.lights.tree as lighttree
from manylights.analysis.stats import chi2_test, sidak_alpha
from manylights.renderer.records import LIGHT_TREE_NODE_DTYPE, light_power, light_records
from manylights.renderer.program import COMMON_HEAD
from manylights.lights.tree import (DEPTH_LIMIT, NOT_IN_TREE, build_light_tree, light_bounds,
                                    node_importance)
from manylights.lights.tree_nodes import decoded, pack_nodes, tree_frame
from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_POINT, LIGHT_TRIANGLE, Lights

from clprograms import build_test_program

# --------------------------------------------------------------------------------------------
# Scenes


def random_lights(rng, n=200, zero=0, p_point=0.25, spread=2.0):
    """Area (parallelogram, triangle) and point lights in [-spread, spread]^3, random sizes and
    orientations, power over 4 decades; the first `zero` have no emission."""
    kind = rng.choice([LIGHT_PARALLELOGRAM, LIGHT_TRIANGLE, LIGHT_POINT], n,
                      p=[(1 - p_point) / 2, (1 - p_point) / 2, p_point]).astype(np.int32)
    p = rng.uniform(-spread, spread, (n, 3))
    e1 = rng.normal(0, 0.25, (n, 3))
    e2 = rng.normal(0, 0.25, (n, 3))
    point = kind == LIGHT_POINT
    e1[point] = 0.0
    e2[point] = 0.0
    emission = 10 ** rng.uniform(-2, 2, (n, 1)) * rng.uniform(0.3, 1.0, (n, 3))
    emission[:zero] = 0.0
    return Lights(kind, p, e1, e2, emission)


def vertices(lights, i):
    """Float64 vertices of light i from its float32 record (what the device holds)."""
    f = lambda a: np.asarray(a[i], np.float32).astype(np.float64)
    p, e1, e2 = f(lights.p), f(lights.e1), f(lights.e2)
    if lights.type[i] == LIGHT_POINT:
        return [p]
    v = [p, p + e1, p + e2]
    return v + [p + e1 + e2] if lights.type[i] == LIGHT_PARALLELOGRAM else v


def can_contribute(lights, x, n):
    """Exact geometry: positive power, and (area) x strictly in front of the light's plane with
    some vertex strictly above x's horizon, or (point) the light above the horizon."""
    power = light_power(lights)
    normal = lights.normal.astype(np.float32).astype(np.float64)
    out = np.zeros(len(lights), bool)
    for i in range(len(lights)):
        if not power[i] > 0:
            continue
        v = vertices(lights, i)
        above = any(np.dot(n, y - x) > 0 for y in v)
        front = lights.type[i] == LIGHT_POINT or np.dot(normal[i], x - v[0]) > 0
        out[i] = above and front
    return out


def random_points(rng, k, spread=1.5):
    p = rng.uniform(-spread, spread, (k, 3))
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p, n


# --------------------------------------------------------------------------------------------
# Host invariants


def angle_between(a, b):
    """Angles between directions a, b (3, ...) (accurate near 0 and pi, unlike arccos)."""
    a = a / np.linalg.norm(a, axis=0)
    b = b / np.linalg.norm(b, axis=0)
    return 2 * np.arctan2(np.linalg.norm(a - b, axis=0), np.linalg.norm(a + b, axis=0))


def leaves_of(tree):
    leaf = np.flatnonzero(tree.is_leaf)
    return leaf, tree.child[leaf]


def walk_trails(tree, lights_idx):
    """Node reached by following each light's trail from the root; -1 if it leaves the tree."""
    is_leaf, child = tree.is_leaf, tree.child
    node = np.zeros(len(lights_idx), np.int64)
    trail = tree.trails[lights_idx]
    for d in range(DEPTH_LIMIT + 1):
        interior = ~is_leaf[node]
        if not interior.any():
            break
        bit = ((trail >> np.uint64(d)) & np.uint64(1)).astype(np.int64)
        node = np.where(interior, child[node] + bit, node)
    return np.where(is_leaf[node], node, -1)


def parents(tree):
    par = np.full(tree.num_nodes, -1, np.int64)
    inner = np.flatnonzero(~tree.is_leaf)
    par[tree.child[inner]] = inner
    par[tree.child[inner] + 1] = inner
    return par


def check_tree(lights, tree):
    assert tree.nodes.dtype == LIGHT_TREE_NODE_DTYPE and LIGHT_TREE_NODE_DTYPE.itemsize == 32
    nodes = tree.decoded()
    assert tree.trails.dtype == np.uint64 and tree.trails.shape == (len(lights),)
    assert tree.depth <= DEPTH_LIMIT
    power = light_power(lights) if len(lights) else np.zeros(0)
    in_tree = power > 0
    np.testing.assert_array_equal(tree.in_tree, in_tree)
    assert np.all(tree.trails[~in_tree] == NOT_IN_TREE)
    if not in_tree.any():
        assert tree.num_nodes == 1 and nodes["is_leaf"][0] and nodes["child"][0] == -1
        return
    ids = np.flatnonzero(in_tree)
    M = ids.size
    assert tree.num_nodes == 2 * M - 1

    # Every light of positive power is in exactly one leaf, and its trail leads there.
    leaf, light_of_leaf = leaves_of(tree)
    np.testing.assert_array_equal(np.sort(light_of_leaf), ids)
    reached = walk_trails(tree, ids)
    assert np.all(reached >= 0)
    np.testing.assert_array_equal(nodes["child"][reached], ids)
    # Trails use only the bits of the path (bit 63 free) and the deepest has `depth` bits.
    depth_of = np.zeros(tree.num_nodes, np.int64)
    par = parents(tree)
    assert par[0] == -1 and np.all(par[1:] >= 0) and np.all(par[1:] < np.arange(1, tree.num_nodes))
    for i in range(1, tree.num_nodes):   # parents come first (top-down numbering)
        depth_of[i] = depth_of[par[i]] + 1
    assert depth_of.max() == tree.depth
    assert np.all(tree.trails[ids] >> np.uint64(63) == 0)
    assert np.all(tree.trails[ids] >> depth_of[reached].astype(np.uint64) == 0)

    # Interior: phi is the float64 sum of the children's (before the cast), stored phi is its
    # float32's upper half (8 bits of mantissa: within 2^-8).
    inner = np.flatnonzero(~nodes["is_leaf"])
    a = nodes["child"][inner].astype(np.int64)
    phi = tree.phi64
    np.testing.assert_array_equal(phi[inner], phi[a] + phi[a + 1])
    np.testing.assert_allclose(phi[leaf], power[light_of_leaf], rtol=1e-15)
    np.testing.assert_allclose(nodes["phi"], phi, rtol=2.0**-8)
    assert np.all(nodes["phi"] > 0)
    # Leaf cones are the light's normal, exactly where it is axis-aligned (area), or the whole
    # sphere (point); sin_theta_o is the sine of the stored cos_theta_o.
    lt = lights.type[light_of_leaf]
    area = lt != LIGHT_POINT
    normal32 = lights.normal[light_of_leaf].astype(np.float32)
    aligned = area & (np.count_nonzero(normal32 == 0, axis=1) == 2)
    np.testing.assert_array_equal(nodes["cos_theta_o"][leaf[aligned]], 1.0)
    np.testing.assert_array_equal(nodes["cos_theta_o"][leaf[~area]], -1.0)
    cos_o = nodes["cos_theta_o"].astype(np.float64)
    np.testing.assert_allclose(nodes["sin_theta_o"], np.sqrt(1 - cos_o**2), rtol=1e-6, atol=1e-7)
    assert np.all(np.linalg.norm(nodes["w"].astype(np.float64), axis=1) <= 1 + 1e-7)

    # Every node's box contains the vertices (from the float32 records) of all the lights
    # below it: the leaf's, then its ancestors' by walking up.
    sel = np.arange(M) if M <= 300 else np.linspace(0, M - 1, 300).astype(np.int64)
    verts = [np.array(vertices(lights, light_of_leaf[k])) for k in sel]
    node = leaf[sel]
    while True:
        lo = nodes["lo"][node].astype(np.float64)
        hi = nodes["hi"][node].astype(np.float64)
        for j, v in enumerate(verts):
            assert np.all((v >= lo[j]) & (v <= hi[j])), f"light outside node {node[j]}"
        up = par[node]
        if not (up >= 0).any():
            break
        node = np.where(up >= 0, up, node)

    # Every node's cone contains the normals of all the lights below it (the leaf and its
    # ancestors by walking up from each leaf), to float32 rounding of cos_theta_o.
    normal = lights.normal[light_of_leaf]
    node = leaf.copy()
    live = np.ones(node.size, bool)
    while live.any():
        w = nodes["w"][node].astype(np.float64)
        cos_o = nodes["cos_theta_o"][node].astype(np.float64)
        full = cos_o <= -1.0
        assert np.all(full[~area]), "a point light's ancestors must have the whole sphere"
        ang = angle_between(w[area].T, normal[area].T)
        theta = np.arccos(np.clip(cos_o[area], -1, 1))
        assert np.all(full[area] | (ang <= theta + 1e-6))
        up = par[node]
        live = up >= 0
        node = np.where(live, up, node)


def test_random_lights_invariants():
    rng = np.random.default_rng(1)
    lights = random_lights(rng, 500, zero=7)
    tree = build_light_tree(lights)
    check_tree(lights, tree)
    assert tree.depth < 40


def test_empty_one_and_zero_power():
    check_tree(Lights.empty(), build_light_tree(Lights.empty()))
    rng = np.random.default_rng(2)
    one = random_lights(rng, 1, p_point=0.0)
    t = build_light_tree(one)
    check_tree(one, t)
    assert t.num_nodes == 1 and t.is_leaf[0] and t.child[0] == 0
    assert t.trails[0] == 0 and t.depth == 0
    zero = random_lights(rng, 5, zero=5)
    t = build_light_tree(zero)
    check_tree(zero, t)
    # One light of positive power among zero-power ones: a one-leaf tree naming it.
    mixed = random_lights(rng, 6, zero=5)
    t = build_light_tree(mixed)
    check_tree(mixed, t)
    assert t.num_nodes == 1 and t.child[0] == 5
    two = random_lights(rng, 2)
    check_tree(two, build_light_tree(two))


def test_only_point_lights_and_only_one_orientation():
    rng = np.random.default_rng(3)
    pts = random_lights(rng, 300, p_point=1.0)
    t = build_light_tree(pts)
    check_tree(pts, t)
    assert np.all(t.nodes["cos_theta_o"] == -1.0)
    # A grid of equal quads facing down: every cone is the one normal.
    k = 12
    x, z = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    n = k * k
    p = np.stack([x.ravel(), np.full(n, 3.0), z.ravel()], 1).astype(float)
    quads = Lights(np.zeros(n, np.int32), p, np.tile([0.5, 0, 0], (n, 1)),
                   np.tile([0, 0, 0.5], (n, 1)), np.ones((n, 3)))
    t = build_light_tree(quads)
    check_tree(quads, t)
    assert np.all(t.nodes["cos_theta_o"] == 1.0)


def test_depth_bounded_for_adversarial_inputs(monkeypatch):
    # 10^4 lights at one point: no plane separates them, median splits, depth ceil(log2 N).
    n = 10_000
    rng = np.random.default_rng(4)
    same = Lights(np.full(n, LIGHT_POINT, np.int32), np.ones((n, 3)), np.zeros((n, 3)),
                  np.zeros((n, 3)), 10 ** rng.uniform(-3, 3, (n, 3)))
    t = build_light_tree(same)
    check_tree(same, t)
    assert t.depth == math.ceil(math.log2(n))
    # Points on one line (every box has zero area, all costs 0): median splits too.
    line = Lights(np.full(n, LIGHT_POINT, np.int32),
                  np.stack([rng.uniform(0, 1, n), np.zeros(n), np.zeros(n)], 1),
                  np.zeros((n, 3)), np.zeros((n, 3)), np.ones((n, 3)))
    t = build_light_tree(line)
    check_tree(line, t)
    assert t.depth <= 20
    # Exponentially spaced clusters with power growing the same way: the cost would peel off
    # a few lights per level; the depth budget must hold.
    m = 400
    x = 1.6 ** np.arange(m // 4).repeat(4)
    expo = Lights(np.zeros(m, np.int32), np.stack([x, np.zeros(m), np.zeros(m)], 1),
                  np.tile([0.1, 0, 0], (m, 1)), np.tile([0, 0, 0.1], (m, 1)),
                  np.stack([x] * 3, 1) ** 0.5)
    t = build_light_tree(expo)
    check_tree(expo, t)
    # The depth budget itself: with a budget of exactly ceil(log2 N) the builder must still
    # fit (every split then has to be a median split in the end).
    lights = random_lights(rng, 300)
    budget = math.ceil(math.log2(300))
    monkeypatch.setattr(lighttree, "DEPTH_LIMIT", budget)
    t = build_light_tree(lights)
    assert t.depth <= budget
    monkeypatch.undo()
    check_tree(lights, t)


def test_cone_union_contains_both():
    rng = np.random.default_rng(5)
    k = 2000
    wa = rng.normal(size=(3, k))
    wb = rng.normal(size=(3, k))
    wa /= np.linalg.norm(wa, axis=0)
    wb /= np.linalg.norm(wb, axis=0)
    ta = rng.uniform(0, math.pi, k) * (rng.random(k) < 0.7)
    tb = rng.uniform(0, math.pi, k) * (rng.random(k) < 0.7)
    ta[:50] = -1.0   # empty cones
    w, t = lighttree.cone_union(wa, ta, wb, tb)
    assert np.all(np.abs(np.linalg.norm(w, axis=0) - 1) < 1e-12)
    for wx, tx in ((wa, ta), (wb, tb)):
        live = tx >= 0
        ang = angle_between(w, wx)
        assert np.all(~live | (t >= math.pi) | (ang + tx <= t + 1e-12))
    np.testing.assert_array_equal(t[:50], tb[:50])


def test_m_omega():
    t = np.linspace(0, math.pi, 181)
    m = lighttree.m_omega(t)
    assert m[0] == pytest.approx(math.pi) and m[-1] == pytest.approx(4 * math.pi)
    assert np.all(np.diff(m) > 0)
    half = t <= math.pi / 2
    np.testing.assert_allclose(lighttree._m_omega_estimate(np.cos(t[half])), m[half], rtol=1e-12)
    np.testing.assert_allclose(lighttree._m_omega_estimate(np.ones(t.size), t.astype(np.float32)),
                               m, rtol=1e-6)


def reference_split(dat, B=lighttree.BUCKETS):
    """The best plane of one node by a plain loop over axes and planes (pbrt's order), with the
    same float32 bucketing and the same cone estimate as the builder: (side, cost)."""
    lo, hi, w, theta, phi = dat[0:3], dat[3:6], dat[6:9], dat[9], dat[10].astype(np.float64)
    cen = np.float32(0.5) * lo + np.float32(0.5) * hi
    diag = (hi.max(1).astype(np.float64) - lo.min(1))
    best, best_side = np.inf, None
    for k in range(3):
        ext = cen[k].max() - cen[k].min()
        if not ext > 0:
            continue
        b = np.minimum((cen[k] - cen[k].min()) * (np.float32(B) / ext), B - 1).astype(int)
        for j in range(B - 1):
            above = b > j
            if above.all() or not above.any():
                continue
            cost = 0.0
            for sel in (~above, above):
                e = hi[:, sel].max(1).astype(np.float64) - lo[:, sel].min(1)
                e /= diag.max()
                area = e[0] * e[1] + e[1] * e[2] + e[2] * e[0]
                r = min(np.linalg.norm(w[:, sel].astype(np.float64).sum(1)) / sel.sum(), 1.0)
                t = max(math.acos(r), float(theta[sel].max()))
                cost += phi[sel].sum() / phi.sum() * lighttree.m_omega(t) * area
            cost *= diag.max() / diag[k]
            if cost < best * (1 - 1e-9):
                best, best_side = cost, above
    return best_side, best


@pytest.mark.parametrize("kind", ["points", "quads", "mixed"])
def test_split_matches_reference(kind):
    """The builder's vectorised split (entries, running sums and offset scans over many nodes
    at once) picks the plane a plain loop picks, node by node."""
    rng = np.random.default_rng({"points": 1, "quads": 2, "mixed": 3}[kind])
    counts = rng.integers(3, 60, 40)
    counts[:3] = (3, 200, 1000)
    M = counts.sum()
    p_point = {"points": 1.0, "quads": 0.0, "mixed": 0.3}[kind]
    lights = random_lights(rng, M, p_point=p_point, spread=5.0)
    if kind == "quads":   # one orientation: the cone estimate is exact (0)
        lights.e1[:] = rng.uniform(0.1, 0.5, (M, 1)) * [1.0, 0, 0]
        lights.e2[:] = rng.uniform(0.1, 0.5, (M, 1)) * [0, 0, 1.0]
        lights.type[:] = LIGHT_PARALLELOGRAM
    lo, hi, w, theta = light_bounds(lights)
    dat = np.zeros((12, M), np.float32)
    dat[0:3], dat[3:6], dat[6:9], dat[9], dat[10] = lo, hi, w, theta, light_power(lights)
    side, ok, _ = lighttree._best_splits(dat, counts.astype(np.int64), lighttree.BUCKETS)
    assert ok.all()
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    for s0, c in zip(start, counts):
        want, _ = reference_split(dat[:, s0:s0 + c])
        np.testing.assert_array_equal(side[s0:s0 + c], want)


# --------------------------------------------------------------------------------------------
# Device

KERNEL = """
inline Scene tree_scene(global const Light *lights, int num_lights,
                        global const LightTreeNode *tree, global const float *frame,
                        global const ulong *trails)
{
    Scene s;
    s.tri_packets = 0;
    s.tri_material = 0;
    s.tri_light = 0;
    s.nodes = 0;
    s.materials = 0;
    s.lights = lights;
    s.alias = 0;
    s.tree = tree;
    s.tree_frame = frame;
    s.tree_trails = trails;
    s.cdf = 0;
    s.num_triangles = 0;
    s.num_lights = num_lights;
    return s;
}

inline ShadingPoint tree_point(global const float *points, int k)
{
    ShadingPoint sp;
    sp.p = vload3(0, points + 6 * k);
    sp.n = vload3(0, points + 6 * k + 3);
    sp.wo = sp.n;
    sp.albedo = (float3)(1.0f);
    sp.material = 0;
    return sp;
}

kernel void tree_sample(global const Light *lights, int num_lights,
                        global const LightTreeNode *tree, global const float *frame,
                        global const ulong *trails,
                        global const float *points, uint items_per_point, uint per_item,
                        uint seed, global int *chosen, global float *pmf)
{
    uint g = get_global_id(0);
    int k = g / items_per_point;
    uint j = g % items_per_point;
    Scene s = tree_scene(lights, num_lights, tree, frame, trails);
    ShadingPoint sp = tree_point(points, k);
    for (uint i = 0; i < per_item; ++i) {
        Rng r = rng_init(seed, 7u, (uint)k, j * per_item + i);
        LightChoice c = light_sampler_sample(&s, &sp, rng_next2(&r));
        chosen[(size_t)g * per_item + i] = c.light;
        pmf[(size_t)g * per_item + i] = c.pmf;
    }
}

kernel void tree_pmf(global const Light *lights, int num_lights,
                     global const LightTreeNode *tree, global const float *frame,
                     global const ulong *trails,
                     global const float *points, global float *pmf)
{
    int k = get_global_id(0), l = get_global_id(1);
    Scene s = tree_scene(lights, num_lights, tree, frame, trails);
    ShadingPoint sp = tree_point(points, k);
    pmf[k * num_lights + l] = light_sampler_pmf(&s, &sp, l);
}

kernel void tree_importance(global const LightTreeNode *tree, global const float *frame,
                            int num_nodes, global const float *points, global float *out)
{
    int k = get_global_id(0), i = get_global_id(1);
    ShadingPoint sp = tree_point(points, k);
    Scene s;
    s.tree_frame = frame;
    TreeFrame f = tree_frame(&s);
    out[k * num_nodes + i] = light_bounds_importance(tree, &f, i, sp.p, sp.n);
}
"""
DEFINES = ("ESTIMATOR_TREE", "ESTIMATOR_SELECTS_ONE", "HAVE_LIGHT_PARALLELOGRAM",
           "HAVE_LIGHT_TRIANGLE", "HAVE_LIGHT_POINT")
FILES = list(COMMON_HEAD) + ["lights/tree_descent.cl", "lights/tree.cl", "lights/select_one.cl"]


class TreeDevice:
    def __init__(self, ctx, lights):
        self.ctx = ctx
        self.queue = cl.CommandQueue(ctx)
        self.prg = build_test_program(ctx, KERNEL, DEFINES, FILES)
        self.tree = build_light_tree(lights)
        self.n = len(lights)
        mf = cl.mem_flags
        ro = mf.READ_ONLY | mf.COPY_HOST_PTR
        trails = self.tree.trails if self.n else np.zeros(1, np.uint64)
        self.frame = cl.Buffer(ctx, ro, hostbuf=self.tree.frame)
        self.bufs = [cl.Buffer(ctx, ro, hostbuf=light_records(lights)), np.int32(self.n),
                     cl.Buffer(ctx, ro, hostbuf=self.tree.nodes), self.frame,
                     cl.Buffer(ctx, ro, hostbuf=trails)]

    def _points(self, p, n):
        pts = np.ascontiguousarray(np.concatenate([p, n], 1), np.float32).reshape(-1)
        return cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=pts)

    def _out(self, shape, dtype):
        a = np.empty(shape, dtype)
        return a, cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, max(a.nbytes, 4))

    def sample(self, p, n, samples, per_item=512, seed=11):
        k = len(p)
        items = samples // per_item
        chosen, bc = self._out((k, samples), np.int32)
        pmf, bp = self._out((k, samples), np.float32)
        self.prg.tree_sample(self.queue, (k * items,), None, *self.bufs, self._points(p, n),
                             np.uint32(items), np.uint32(per_item), np.uint32(seed), bc, bp)
        cl.enqueue_copy(self.queue, chosen, bc)
        cl.enqueue_copy(self.queue, pmf, bp)
        return chosen, pmf

    def pmfs(self, p, n):
        out, b = self._out((len(p), self.n), np.float32)
        if self.n:
            self.prg.tree_pmf(self.queue, (len(p), self.n), None, *self.bufs, self._points(p, n), b)
            cl.enqueue_copy(self.queue, out, b)
        return out

    def importance(self, p, n, nodes=None, frame=None):
        nodes = self.tree.nodes if nodes is None else nodes
        mf = cl.mem_flags
        nb = cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=nodes)
        fb = self.frame if frame is None else cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR,
                                                        hostbuf=np.asarray(frame, np.float32))
        out, b = self._out((len(p), len(nodes)), np.float32)
        if not hasattr(self, "_importance"):
            self._importance = cl.Kernel(self.prg, "tree_importance")
        self._importance(self.queue, (len(p), len(nodes)), None, nb, fb,
                                 np.int32(len(nodes)), self._points(p, n), b)
        cl.enqueue_copy(self.queue, out, b)
        return out


def dead_ends(tree, imp):
    """(P,) bool: some choice the descent reaches by positive weights (from a root of positive
    importance) finds both weights 0 (the bounds are not monotone). pbrt gives up there;
    tree.cl goes on by the children's powers, so that the pmf still sums to 1. The weights are
    tree.cl's: a choice at even depth weighs each child by the sum of its children's
    importances (its own if it is a leaf), one at odd depth by the child's importance.
    imp: (P, K) node importances."""
    leaf = tree.is_leaf
    kids = tree.child
    reach = np.zeros(imp.shape, bool)
    reach[:, 0] = (not leaf[0]) & (imp[:, 0] > 0)
    depth = np.zeros(tree.num_nodes, np.int64)
    out = np.zeros(imp.shape[0], bool)
    for i in np.flatnonzero(~leaf):                   # parents before children
        c = kids[i]
        depth[c] = depth[c + 1] = depth[i] + 1
        w = []
        for x in (c, c + 1):
            if depth[i] % 2 == 0 and not leaf[x]:
                w.append(imp[:, kids[x]] + imp[:, kids[x] + 1])
            else:
                w.append(imp[:, x])
        live, live2 = w[0] > 0, w[1] > 0
        out |= reach[:, i] & ~live & ~live2
        reach[:, c] = reach[:, i] & live
        reach[:, c + 1] = reach[:, i] & live2
    return out


def random_scene():
    """Lights of every orientation around random points: much culling, and dead ends (see
    dead_ends)."""
    rng = np.random.default_rng(2024)
    lights = random_lights(rng, 200, zero=4)
    p, n = random_points(rng, 12)
    # A point that sees no light: below everything, facing down.
    p = np.concatenate([p, [[0.0, -50.0, 0.0]]])
    n = np.concatenate([n, [[0.0, -1.0, 0.0]]])
    return lights, p, n


def ceiling_scene():
    """Area lights facing down from above points facing up (point lights among them): no
    bound culls anything."""
    rng = np.random.default_rng(77)
    lights = random_lights(rng, 200, zero=3)
    m = len(lights)
    lights.p[:, 1] = rng.uniform(2.0, 3.0, m)
    area = lights.type != LIGHT_POINT
    z = np.zeros(m)
    lights.e1[area] = np.stack([rng.uniform(0.05, 0.5, m), z, z], 1)[area]   # normal -y
    lights.e2[area] = np.stack([z, z, rng.uniform(0.05, 0.5, m)], 1)[area]
    p = np.stack([rng.uniform(-1.5, 1.5, 8), rng.uniform(-1.0, 0.0, 8), rng.uniform(-1.5, 1.5, 8)], 1)
    n = np.tile([0.0, 1.0, 0.0], (8, 1))
    return lights, p, n


SCENES = {"random": random_scene, "ceiling": ceiling_scene}
SAMPLES = 1 << 17


@pytest.fixture(scope="module")
def scene():
    return random_scene()


@pytest.mark.parametrize("name", sorted(SCENES))
def test_sampler_against_pmf(ctx_factory, name):
    lights, p, n = SCENES[name]()
    dev = TreeDevice(ctx_factory(), lights)
    chosen, pmf_sampled = dev.sample(p, n, SAMPLES)
    pmf = dev.pmfs(p, n)
    imp = dev.importance(p, n)
    N = len(lights)
    alpha = sidak_alpha(0.01, len(p))
    for k in range(len(p)):
        c, ps, pk = chosen[k], pmf_sampled[k], pmf[k]
        can = can_contribute(lights, p[k], n[k])
        # (d) a light that can contribute has pmf > 0; one of pmf 0 is never sampled.
        zero = np.flatnonzero(can & (pk == 0))
        assert zero.size == 0, f"point {k}: contributing lights {zero} have pmf 0"
        assert np.all(pk >= 0) and np.all(pk <= 1)
        hit = c >= 0
        assert np.all(pk[c[hit]] > 0)
        # (b) the pmf sample returns is pmf(light), bit for bit; NO_LIGHT comes with 0.
        np.testing.assert_array_equal(ps[hit], pk[c[hit]])
        assert np.all(ps[~hit] == 0) and np.all(c[~hit] == -1)
        total = float(pk.astype(np.float64).sum())
        if not imp[k, 0] > 0:
            # NO_LIGHT exactly where the root's importance is 0 (then nothing contributes).
            assert not can.any() and total == 0 and not hit.any()
            continue
        # (c) the pmf sums to 1 when the root's importance is positive, and NO_LIGHT never comes.
        assert abs(total - 1) <= 1e-5, f"point {k}: pmf sums to {total}"
        assert hit.all()
        # (a) frequencies against the pmf.
        obs = np.bincount(c, minlength=N)
        res = chi2_test(obs, pk.astype(np.float64) * SAMPLES)
        assert res.passed(alpha), f"point {k}: chi2 {res}"
    dead = dead_ends(dev.tree, imp)
    if name == "random":
        # The point that sees nothing: no light, all pmfs 0; and the descent's fallback (two
        # children of importance 0 below a node of positive importance) is exercised.
        assert imp[-1, 0] == 0 and np.all(chosen[-1] == -1) and np.all(pmf[-1] == 0)
        assert dead.sum() >= 3
    else:
        assert not dead.any()


def random_nodes(rng, k):
    """k device nodes of random boxes, cones and powers, and their frame."""
    c = rng.uniform(-2, 2, (k, 3))
    h = rng.uniform(0, 1, (k, 3)) * (rng.random((k, 1)) < 0.9)
    lo, hi = (c - h).astype(np.float32), (c + h).astype(np.float32)
    frame = tree_frame(lo.min(axis=0), hi.max(axis=0))
    w = rng.normal(size=(k, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    theta = np.where(rng.random(k) < 0.2, math.pi, rng.uniform(0, math.pi, k))
    theta[rng.random(k) < 0.2] = 0.0
    nodes = pack_nodes(lo, hi, w, theta, 10 ** rng.uniform(-2, 3, k), np.arange(k) + 1,
                       np.zeros(k, bool), frame)
    return nodes, frame


def test_importance_matches_reference(ctx_factory, scene):
    """The device's importance against the float64 reference, on the tree's own nodes and on
    random ones (boxes, cones, powers) at random points: equal to float32 error where both are
    positive, and culled by one alone only at a threshold."""
    lights, _, _ = scene
    rng = np.random.default_rng(7)
    dev = TreeDevice(ctx_factory(), lights)
    p, n = random_points(rng, 64, spread=3.0)
    for nodes, frame in ((dev.tree.nodes, dev.tree.frame), random_nodes(rng, 400)):
        got = dev.importance(p, n, nodes, frame).astype(np.float64)
        dec = decoded(nodes, frame)
        ref = node_importance(dec, p.astype(np.float32), n.astype(np.float32), float(frame[7]))
        lo, hi = dec["lo"].astype(np.float64), dec["hi"].astype(np.float64)
        v = p[:, None] - 0.5 * (lo + hi)
        scale = dec["phi"].astype(np.float64) / np.maximum(
            np.einsum("pki,pki->pk", v, v), 0.5 * np.linalg.norm(hi - lo, axis=-1))
        both = (got > 0) & (ref > 0)
        assert both.mean() > 0.2
        np.testing.assert_array_less(np.abs(got - ref)[both], (1e-4 * scale + 1e-5 * ref)[both])
        # Where one culls and the other does not, the reference must be at its thresholds: its
        # value is then tiny against the node's scale.
        differ = (got > 0) != (ref > 0)
        assert differ.mean() < 1e-3
        np.testing.assert_array_less(np.maximum(got, ref)[differ], 1e-3 * scale[differ])


def wall_lights():
    """A 2 x 2 x 2 room with 8 x 8 small lights 1 mm in front of each of its walls and its
    ceiling, facing in, and points on every wall, the floor and the ceiling, facing in (some
    tilted): from a wall, that wall's lights are behind their emitting side and the lights of
    the wall or ceiling behind the point's plane cannot contribute either."""
    rng = np.random.default_rng(31)
    u = np.linspace(-0.8, 0.8, 8)
    a, b = (g.ravel() for g in np.meshgrid(u, u, indexing="ij"))
    s, off = 0.04, 1e-3
    rows = []   # (centre, e1, e2) per wall, cross(e1, e2) facing into the room
    for axis in range(3):
        for sign in (-1.0, 1.0):
            if axis == 1 and sign < 0:
                continue                          # no lights on the floor
            c = np.zeros((64, 3))
            c[:, axis] = sign * (1 - off)
            others = [k for k in range(3) if k != axis]
            c[:, others[0]], c[:, others[1]] = a, b
            e1 = np.zeros((64, 3))
            e2 = np.zeros((64, 3))
            e1[:, others[0]] = s
            e2[:, others[1]] = s
            if np.dot(np.cross(e1[0], e2[0]), c[0]) > 0:     # make it face the room's centre
                e1, e2 = e2, e1
            rows.append((c - 0.5 * (e1 + e2), e1, e2))
    p = np.concatenate([r[0] for r in rows])
    e1 = np.concatenate([r[1] for r in rows])
    e2 = np.concatenate([r[2] for r in rows])
    m = len(p)
    lights = Lights(np.full(m, LIGHT_PARALLELOGRAM, np.int32), p, e1, e2,
                    10 ** rng.uniform(0, 2, (m, 1)) * np.ones((1, 3)))
    pts, nrm = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            for _ in range(6):
                x = rng.uniform(-0.9, 0.9, 3)
                x[axis] = sign
                n = np.zeros(3)
                n[axis] = -sign
                n += 0.3 * rng.normal(size=3) * (rng.random() < 0.5)
                n[axis] = -sign * abs(n[axis])
                pts.append(x), nrm.append(n / np.linalg.norm(n))
    return lights, np.array(pts), np.array(nrm)


def test_box_tests_cull_what_cannot_contribute(ctx_factory):
    """The tree's box tests: at points on the walls of a room lined with lights, facing in as a
    render's points there do, no mass goes to the lights that cannot contribute (those on the
    point's own wall, 1 mm in front of it and facing away, and those behind its tangent
    plane), and every light that can keeps a positive pmf. (Bounding spheres alone put about
    a quarter of the mass there.) At tilted points the only mass on them is through the
    descent's dead ends (dead_ends: both children culled below a node the sphere admits), and
    little of it."""
    lights, p, n = wall_lights()
    dev = TreeDevice(ctx_factory(), lights)
    pmf = dev.pmfs(p, n).astype(np.float64)
    dead = dead_ends(dev.tree, dev.importance(p, n))
    tilted = np.count_nonzero(np.abs(n) > 1e-12, axis=1) > 1
    assert 0.3 < tilted.mean() < 0.7
    wasted = np.zeros(len(p))
    for k in range(len(p)):
        can = can_contribute(lights, p[k], n[k])
        assert can.any() and np.all(pmf[k][can] > 0)
        assert abs(pmf[k].sum() - 1) < 1e-5
        wasted[k] = pmf[k][~can].sum()
    assert np.all(wasted[~tilted] == 0.0), wasted[~tilted].max()
    assert np.all(dead[wasted > 0])
    assert wasted.mean() < 0.05, wasted.mean()


@pytest.mark.parametrize("offset", [0.0, 1000.0])
def test_conservative_at_grazing_points(ctx_factory, offset):
    """Lights just above a point's horizon, and points just in front of an area light's plane,
    the tight cases of the bounds (for a point light the bound is exact but for the slack),
    also far from the origin where float32 coordinates are coarse: every light the exact
    geometry lets contribute keeps a positive pmf."""
    rng = np.random.default_rng(9)
    lights = random_lights(rng, 80, p_point=0.5)
    lights.p += offset
    dev = TreeDevice(ctx_factory(), lights)
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)
    ps, ns, want = [], [], []
    for i in range(len(lights)):
        v = vertices(lights, i)
        ctr = np.mean(v, axis=0)
        for dist in (0.05, 1.0, 20.0):
            for margin in (1e-3, 1e-5, 1e-6):
                u = rng.normal(size=3)
                u /= np.linalg.norm(u)
                x = f32(ctr - dist * u)
                # n nearly perpendicular to the direction to the light's highest point, tilted
                # `margin` radians towards it.
                t = rng.normal(size=3)
                hi = max(v, key=lambda q: np.dot(t, q - x))
                d = (hi - x) / np.linalg.norm(hi - x)
                t -= np.dot(t, d) * d
                t /= np.linalg.norm(t)
                ps.append(x), ns.append(f32(math.cos(margin) * t + math.sin(margin) * d))
                want.append(i)
        if lights.type[i] != LIGHT_POINT:
            # In front of the plane by `margin` of the distance, looking at the light.
            nl = lights.normal[i]
            for margin in (1e-4, 1e-6):
                t = rng.normal(size=3)
                t -= np.dot(t, nl) * nl
                x = f32(ctr + 3.0 * t / np.linalg.norm(t) + margin * 3.0 * nl)
                nn = (ctr - x) / np.linalg.norm(ctr - x)
                ps.append(x), ns.append(f32(nn)), want.append(i)
    p, n = np.array(ps), np.array(ns)
    pmf = dev.pmfs(p, n)
    checked = 0
    for k, i in enumerate(want):
        if can_contribute(lights, p[k], n[k])[i]:
            checked += 1
            assert pmf[k, i] > 0, f"grazing case {k} (light {i}, type {lights.type[i]}) has pmf 0"
    assert checked > 0.4 * len(want), (checked, len(want))


def test_small_trees_on_device(ctx_factory):
    rng = np.random.default_rng(12)
    p, n = random_points(rng, 6)
    ctx = ctx_factory()
    for lights in (random_lights(rng, 1, p_point=1.0), random_lights(rng, 1, p_point=0.0),
                   random_lights(rng, 3, zero=3), random_lights(rng, 2), random_lights(rng, 5, zero=4)):
        dev = TreeDevice(ctx, lights)
        chosen, pmf_s = dev.sample(p, n, 1024)
        pmf = dev.pmfs(p, n)
        for k in range(len(p)):
            can = can_contribute(lights, p[k], n[k])
            assert np.all(pmf[k][can] > 0)
            hit = chosen[k] >= 0
            np.testing.assert_array_equal(pmf_s[k][hit], pmf[k][chosen[k][hit]])
            total = pmf[k].sum()
            assert total == 0 or abs(total - 1) < 1e-6
            if total == 0:
                assert not hit.any()
