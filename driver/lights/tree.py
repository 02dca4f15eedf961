"""The light tree: a BVH over the lights for the `tree` light sampler (Conty Estevez & Kulla
2018, "Importance Sampling of Many Lights with Adaptive Tree Splitting"; the facts and
formulas of pbrt-v4's BVHLightSampler and LightBounds). cl/lights/tree_descent.cl walks it.

Layout (records.LIGHT_TREE_NODE, the device's LightTreeNode, 32 bytes a node; the encoding
is manylights.lights.tree_nodes'):

- node 0 is the root; an interior node names its children ``child`` and ``child + 1``
  (siblings are adjacent: the device reads and evaluates them together); a leaf holds one
  light (``child = -light - 1``);
- every node bounds the lights below it: a box (quantised in the tree's frame, containing
  their float32 box; the device computes its bounding sphere), their power ``phi``
  (luminance, records.light_power) and a normal cone (axis ``w``, ``cos_theta_o`` and
  ``sin_theta_o``: every light's normal lies within theta_o of w) with the emission spread
  theta_e = pi/2 beyond it, the same for every node (manylights.constants.TREE_COS_THETA_E:
  one-sided diffuse area lights and point lights both emit over a hemisphere around each
  direction of their cone; a point light's cone is the whole sphere, cos_theta_o = -1);
- ``trails[l]`` holds the path from the root to light l's leaf: bit d is 1 where the path
  takes the second child at depth d. The depth is at most 63 (DEPTH_LIMIT), so bit 63 of a
  real trail is always 0; lights of zero (or non-finite) power are left out of the tree, since
  they cannot contribute, and get the sentinel NOT_IN_TREE (all 64 bits set), which the
  device recognises by bit 63 (their pmf is 0);
- with no light of positive power (N = 0 included) the tree is one dummy leaf of light -1
  (NO_LIGHT), which the device never samples.

Precision: powers and cones are aggregated in float64, bottom-up (a parent's phi is the
float64 sum of its children's, `LightTree.phi64`; its cone pbrt's DirectionCone Union of
theirs), then stored: cos_theta_o rounded down (a wider cone), phi kept positive and finite.
Boxes are rounded outward (np.nextafter) to float32 at the leaves and united in float32,
which is exact and the same as rounding the float64 union outward; their quantisation rounds
outward again. Light geometry is taken from the float32 values the device holds
(records.light_records): leaf boxes contain the device's light.

Builder: top down, *level by level*, vectorised with numpy as manylights.accel.bvh (every node of a
level at once; the Python loops are over levels, axes and chunks of nodes, never over lights
or nodes). One light per leaf. A node of 2 lights splits into its two; larger ones at the
cheapest of the 11 planes per axis between 12 buckets of light centroids, by pbrt's cost

    cost(plane) = Kr * (phi_b M_omega(b) A(b) + phi_a M_omega(a) A(a)),
    Kr = max_extent(node) / extent(node, axis),
    M_omega = 2 pi (1 - cos theta_o)
              + pi/2 (2 theta_w sin theta_o - cos(theta_o - 2 theta_w) - 2 theta_o sin theta_o
                      + cos theta_o),   theta_w = min(theta_o + theta_e, pi),

with A the surface area of the box of the lights below (b) or above (a) the plane (the first
cheapest plane wins, axes x, y, z in turn, as pbrt's loop). Only the normal cones of the two
sides are not pbrt's Union of their lights' cones: Unions cannot be accumulated in running
scans (and would cost most of the build), so a side's cone, which only ranks the planes, is
estimated from running sums: half-angle arccos(|sum of its normals| / count) (exact for two
normals, 0 for equal ones), or its largest light cone if larger (pi with a point light). The
cones stored in the tree are the exact bottom-up Unions. A node is split at its median
centroid on its widest centroid axis instead when all its centroids coincide (or all planes
cost 0: points on one line), and when the plane's larger side would need more levels than
DEPTH_LIMIT leaves: a median split halves a node, so a node of n lights at depth d needs
d + ceil(log2 n) <= 63, which holds at the root and is kept by every split.

Lights with power 0 are left out; with none left the tree is the dummy leaf above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from manylights.renderer.records import LIGHT_TREE_NODE_DTYPE, light_power
from manylights.constants import TREE_MAX_DEPTH
from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_POINT, Lights
from manylights.lights.cones import (THETA_E, _cross, _m_omega_estimate, _norm,  # noqa: F401
                                     cone_union, m_omega)
from manylights.lights.tree_nodes import (decoded, pack_nodes, round_down_f32, round_up_f32,
                                          tree_frame)
from manylights.lights.tree_reference import node_importance  # noqa: F401  (tests use it from here)

DEPTH_LIMIT = TREE_MAX_DEPTH - 1        # trails are 64-bit; bit 63 marks "not in the tree"
NOT_IN_TREE = np.uint64(0xFFFF_FFFF_FFFF_FFFF)
BUCKETS = 12
_SEG_CHUNK = 1 << 13                    # nodes binned together at most
_LIGHT_CHUNK = 1 << 17                  # lights binned together (soft limit; ~400 B each)
_NODE_CHUNK = 1 << 16                   # nodes (or lights) converted together
_F32_MIN = float(np.finfo(np.float32).tiny)
_F32_MAX = float(np.finfo(np.float32).max)


@dataclass
class LightTree:
    nodes: np.ndarray     # LIGHT_TREE_NODE_DTYPE, (num_nodes,)
    frame: np.ndarray     # (8,) float32: the frame the nodes' boxes are quantised in
    trails: np.ndarray    # (N,) uint64; NOT_IN_TREE for lights left out (zero power)
    depth: int            # most edges from the root to a leaf (<= DEPTH_LIMIT)
    phi64: np.ndarray | None = None   # (num_nodes,) float64 power before the float32 cast

    @property
    def is_leaf(self) -> np.ndarray:
        return self.nodes["child"] <= 0

    @property
    def child(self) -> np.ndarray:
        """(num_nodes,) int64: an interior node's first child, a leaf's light (-1: none)."""
        c = self.nodes["child"].astype(np.int64)
        return np.where(c <= 0, -c - 1, c)

    def decoded(self) -> np.ndarray:
        """The nodes' bounds as the device computes with them (tree_nodes.DECODED_DTYPE)."""
        return decoded(self.nodes, self.frame)

    @property
    def num_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def in_tree(self) -> np.ndarray:
        """(N,) bool: the light has a leaf (its power is positive)."""
        return (self.trails >> np.uint64(63)) == 0

    @property
    def nbytes(self) -> int:
        """Device memory of the two buffers."""
        return int(self.nodes.nbytes + self.frame.nbytes + self.trails.nbytes)


# ---------------------------------------------------------------------------------------------
# Per-light bounds

def light_bounds(lights: Lights, idx: np.ndarray | None = None):
    """Bounds of lights `idx` (default all) from their float32 geometry (as the device holds
    it), in float64: lo, hi (3, n) box corners, w (3, n) unit normal (+z for a point light),
    theta (n,) normal-cone half-angle (0 for an area light, pi for a point light)."""
    if idx is None:
        idx = np.arange(len(lights))
    f = lambda a: np.asarray(a, np.float64)[idx].astype(np.float32).astype(np.float64).T
    p, e1, e2 = f(lights.p), f(lights.e1), f(lights.e2)
    kind = np.asarray(lights.type)[idx]
    point = kind == LIGHT_POINT
    e1 = np.where(point, 0.0, e1)
    e2 = np.where(point, 0.0, e2)
    lo, hi = p.copy(), p.copy()
    for v in (p + e1, p + e2, np.where(kind == LIGHT_PARALLELOGRAM, p + e1 + e2, p)):
        np.minimum(lo, v, out=lo)
        np.maximum(hi, v, out=hi)
    n = f(lights.normal)      # the device's normal as is (unit to float32 rounding)
    ln = _norm(n)
    z = np.zeros_like(n)
    z[2] = 1.0
    w = np.where(point | (ln == 0), z, n)
    theta = np.where(point, math.pi, 0.0)
    return lo, hi, w, theta


# ---------------------------------------------------------------------------------------------
# Builder

def _starts(counts):
    out = np.zeros(counts.size, np.int64)
    np.cumsum(counts[:-1], out=out[1:])
    return out


def _need(count):
    """Levels a median-split subtree of `count` lights needs: ceil(log2(count))."""
    return np.frexp(np.maximum(np.asarray(count, np.int64) - 1, 0).astype(np.float64))[1]


def _outward_f32(lo, hi):
    """float64 box corners (3, n) rounded outward to float32, in chunks (memory)."""
    out_lo = np.empty(lo.shape, np.float32)
    out_hi = np.empty(hi.shape, np.float32)
    for i in range(0, lo.shape[1], _NODE_CHUNK):
        j = i + _NODE_CHUNK
        out_lo[:, i:j] = round_down_f32(lo[:, i:j])
        out_hi[:, i:j] = round_up_f32(hi[:, i:j])
    return out_lo, out_hi


def _dummy_tree(trails):
    frame = tree_frame(np.zeros(3), np.zeros(3))
    nodes = pack_nodes(np.zeros((1, 3)), np.zeros((1, 3)), [(0.0, 0.0, 1.0)], [0.0], [0.0],
                       [-1], [True], frame)
    return LightTree(nodes, frame, trails, 0, np.zeros(1))


# Rows of the active per-light array (float32, structure of arrays: one np.take moves all).
# Split decisions only; the stored aggregates come from the float64 light bounds.
_LO, _HI, _W, _TH, _PHI, _POS = slice(0, 3), slice(3, 6), slice(6, 9), 9, 10, 11


# The last tree built by last_light_tree: (a weak reference to its Lights, the tree).
_last_tree: tuple = (None, None)


def last_light_tree(lights: Lights) -> LightTree:
    """build_light_tree(lights), built once for the same Lights object: the structures made
    from one tree (the tree's buffers, the learned estimator's groups) share it."""
    import weakref
    global _last_tree
    ref, tree = _last_tree
    if ref is None or ref() is not lights:
        tree = build_light_tree(lights)
        _last_tree = (weakref.ref(lights), tree)
    return tree


def build_light_tree(lights: Lights, buckets: int = BUCKETS) -> LightTree:
    """The light tree over `lights` (see the module docstring)."""
    if buckets < 2:
        raise ValueError("buckets must be >= 2")
    n_all = len(lights)
    trails = np.full(n_all, NOT_IN_TREE, np.uint64)
    phi_all = light_power(lights) if n_all else np.zeros(0)
    with np.errstate(invalid="ignore"):
        idx = np.flatnonzero(np.isfinite(phi_all) & (phi_all > 0))
    M = idx.size
    if M == 0:
        return _dummy_tree(trails)
    if M >= 2 ** 30:
        raise ValueError(f"too many lights for int32 node indices: {M}")
    phi = phi_all[idx]
    del phi_all
    lo, hi, w, theta = light_bounds(lights, idx)
    # The leaves' boxes in float32, rounded outward: the splits are chosen on these and the
    # nodes' boxes are their unions (the float64 corners are not kept: memory).
    lo, hi = _outward_f32(lo, hi)

    # --- top down: topology --------------------------------------------------------------------
    a_dat = np.empty((12, M), np.float32)
    a_dat[_LO], a_dat[_HI], a_dat[_W], a_dat[_TH] = lo, hi, w, theta
    a_dat[_PHI] = np.clip(phi, _F32_MIN, _F32_MAX)
    a_dat[_POS] = np.arange(M, dtype=np.int32).view(np.float32)   # bits, moved untouched
    num_nodes_max = 2 * M - 1
    child = np.zeros(num_nodes_max, np.int32)
    is_leaf = np.zeros(num_nodes_max, bool)
    interior_levels = []                          # node indices of the interior nodes per level
    num_nodes, level, depth = 1, 0, 0
    if M == 1:
        is_leaf[0] = True
        s_count = np.zeros(0, np.int64)
    else:
        s_count = np.array([M], np.int64)         # the active (interior) nodes of this level
        s_node = np.array([0], np.int64)

    while s_count.size:
        # Nodes of two lights (split into their two without further ado) are kept last.
        S, n = s_count.size, a_dat.shape[1]
        s_start = _starts(s_count)
        a_seg = np.repeat(np.arange(S), s_count)
        S_big = S - int(np.count_nonzero(s_count == 2))
        n_big = int(s_start[S_big]) if S_big < S else n
        side = np.zeros(n, bool)                  # True: to the second child
        side[n_big + 1::2] = True
        if S_big:
            b_count = s_count[:S_big]
            b_start = s_start[:S_big]
            ok = np.empty(S_big, bool)
            wide = np.empty(S_big, np.intp)
            for s0, s1 in _chunks(b_start, b_count):
                t0, t1 = b_start[s0], b_start[s1 - 1] + b_count[s1 - 1]
                side[t0:t1], ok[s0:s1], wide[s0:s1] = _best_splits(
                    a_dat[:, t0:t1], b_count[s0:s1], buckets)
            # Median split where no plane separates the lights (or the costs say nothing) or
            # the plane's larger side would need too many levels: sort the node's lights by
            # centroid on its widest centroid axis and split at the half.
            n_first = np.bincount(a_seg[:n_big][~side[:n_big]], minlength=S_big)
            median = ~ok | (level + 1 + _need(np.maximum(n_first, b_count - n_first)) > DEPTH_LIMIT)
            if median.any():
                t_med = np.flatnonzero(median[a_seg[:n_big]])
                sm = a_seg[t_med]
                ax = wide[sm]
                key = a_dat[ax, t_med] + a_dat[3 + ax, t_med]     # twice the centroid
                perm = t_med[np.lexsort((key, sm))]             # stays within each node's run
                a_dat[:, t_med] = a_dat[:, perm]
                side[t_med] = t_med - s_start[sm] >= s_count[sm] // 2

        # Every active node splits: children get adjacent indices (slots 2 s and 2 s + 1 of
        # this level); a child of one light is a leaf and its light leaves the active arrays;
        # the others' lights are stably reordered child by child (ranks from prefix sums).
        first = ~side
        n_first = np.bincount(a_seg[first], minlength=S)
        child0 = num_nodes + 2 * np.arange(S, dtype=np.int64)
        child[s_node] = child0
        interior_levels.append(s_node)
        num_nodes += 2 * S
        c_count = np.stack([n_first, s_count - n_first], axis=1).ravel()
        c_node = np.stack([child0, child0 + 1], axis=1).ravel()
        slot = 2 * a_seg + side
        fb = np.cumsum(first) - first             # lights going first before each
        rank = fb - np.repeat(fb[s_start], s_count)
        rank = np.where(side, np.arange(n) - np.repeat(s_start, s_count) - rank, rank)
        leaf_slot = c_count == 1
        if leaf_slot.any():
            tl = np.flatnonzero(leaf_slot[slot])
            nd = c_node[slot[tl]]
            child[nd] = a_dat[_POS, tl].view(np.int32)
            is_leaf[nd] = True
            depth = level + 1
        kept = np.flatnonzero(~leaf_slot)
        order = np.argsort(c_count[kept] == 2, kind="stable")  # pairs last
        kept = kept[order]
        k_count = c_count[kept]
        k_start = np.zeros(2 * S, np.int64)
        k_start[kept] = _starts(k_count)
        tk = np.flatnonzero(~leaf_slot[slot])
        src = np.empty(tk.size, np.int64)
        src[k_start[slot[tk]] + rank[tk]] = tk
        a_dat = np.take(a_dat, src, axis=1)
        s_count, s_node = k_count, c_node[kept]
        level += 1

    assert num_nodes == num_nodes_max and depth <= DEPTH_LIMIT
    del a_dat

    # --- trails, top down over nodes; float64 aggregates, bottom up ---------------------------
    node_trail = np.zeros(num_nodes, np.uint64)
    for d, nd in enumerate(interior_levels):
        c = child[nd]
        node_trail[c] = node_trail[nd]
        node_trail[c + 1] = node_trail[nd] | np.uint64(1 << d)
    lf = np.flatnonzero(is_leaf)
    pos = child[lf]                               # position in idx
    trails[idx[pos]] = node_trail[lf]
    del node_trail
    # Boxes in float32 rounded outward at the leaves; a union of those is exact, and equal to
    # rounding the float64 union outward (rounding is monotone).
    # (Each per-light array is freed once moved to the leaves: memory.)
    bmin = np.empty((num_nodes, 3), np.float32)
    bmin[lf] = lo[:, pos].T
    del lo
    bmax = np.empty((num_nodes, 3), np.float32)
    bmax[lf] = hi[:, pos].T
    del hi
    nw = np.empty((3, num_nodes))
    nw[:, lf] = w[:, pos]
    del w
    nth = np.empty(num_nodes)
    nth[lf] = theta[pos]
    del theta
    nphi = np.empty(num_nodes)
    nphi[lf] = phi[pos]
    del phi
    for level_nodes in reversed(interior_levels):
        for i in range(0, level_nodes.size, _NODE_CHUNK):   # chunks: cone_union's temporaries
            nd = level_nodes[i:i + _NODE_CHUNK]
            a = child[nd]
            b = a + 1
            bmin[nd] = np.minimum(bmin[a], bmin[b])
            bmax[nd] = np.maximum(bmax[a], bmax[b])
            nphi[nd] = nphi[a] + nphi[b]
            nw[:, nd], nth[nd] = cone_union(nw[:, a], nth[a], nw[:, b], nth[b])
    child[lf] = idx[pos]                          # leaves name their light
    del idx, pos, lf

    # The device's records (manylights.lights.tree_nodes), converted in chunks (the peak of a
    # 10^6-light build is here: benchmarks/light_memory).
    frame = tree_frame(bmin[0], bmax[0])
    nodes = np.zeros(num_nodes, LIGHT_TREE_NODE_DTYPE)
    for i in range(0, num_nodes, _NODE_CHUNK):
        j = min(num_nodes, i + _NODE_CHUNK)
        pack_nodes(bmin[i:j], bmax[i:j], nw[:, i:j].T, nth[i:j], nphi[i:j], child[i:j],
                   is_leaf[i:j], frame, out=nodes[i:j])
    del child, is_leaf, nw, nth, bmin, bmax
    return LightTree(nodes, frame, trails, depth, nphi)


def _chunks(s_start, s_count):
    """Runs of at most _SEG_CHUNK nodes and about _LIGHT_CHUNK lights."""
    S = s_count.size
    s0 = 0
    while s0 < S:
        s1 = int(np.searchsorted(s_start, s_start[s0] + _LIGHT_CHUNK, side="left"))
        s1 = min(S, s0 + _SEG_CHUNK, max(s1, s0 + 1))
        yield s0, s1
        s0 = s1


def _best_splits(dat, count, B):
    """pbrt's bucketed split cost over a chunk of nodes, each of >= 3 lights.

    dat (12, m) active light rows, grouped by node; count (S,). Returns side (m,) bool (above
    the best plane), ok (S,) (a plane separates the lights and the costs are informative) and
    wide (S,) the widest centroid axis (for a median split).

    Per axis, the non-empty (node, bucket) pairs are "entries", in (node, bucket) order: a
    plane after an empty bucket has the same two sides (and cost) as the plane before it, so
    costs are evaluated after each entry but a node's last (the argmin still finds pbrt's first
    cheapest plane). The sides' counts, powers and normal sums are running sums over a node's
    entries; their boxes running minima / maxima (one np.minimum.accumulate over all nodes,
    node s's coordinates shifted by s times more than the chunk's extent, so no node's running
    value reaches into the next; the rounding this costs is ~1e-11 of the chunk's extent). The
    sides' normal cones, which only rank the planes here, are estimated from the sums:
    half-angle arccos(|sum of normals| / count) (exact for two normals, 0 for equal ones), or
    the largest of the lights' own if larger (pi with a point light); the stored cones are
    exact Unions."""
    S, m = count.size, dat.shape[1]
    start = _starts(count)
    seg = np.repeat(np.arange(S), count)
    lo, hi, w, theta, phi = dat[_LO], dat[_HI], dat[_W], dat[_TH], dat[_PHI]
    cen = 0.5 * lo + 0.5 * hi                                      # (3, m) float32
    c_min = np.minimum.reduceat(cen, start, axis=1)
    c_max = np.maximum.reduceat(cen, start, axis=1)
    ext_c = c_max - c_min
    with np.errstate(divide="ignore", over="ignore"):
        scale = np.where(ext_c > 0, np.float32(B) / ext_c, np.float32(0))
    has_theta = bool(theta.max() > 0)
    g = max(float(np.abs(lo).max()), float(np.abs(hi).max()))
    big = 4.0 * g + 1e-30

    best_cost = np.empty((3, S))
    worst = np.empty((3, S))
    best_b = np.empty((3, S), np.int64)
    bkt = np.empty((3, m), np.int16)
    for k in range(3):
        x = (cen[k] - np.repeat(c_min[k], count)) * np.repeat(scale[k], count)
        b = np.minimum(x, B - 1).astype(np.intp)
        bkt[k] = b
        key = seg * B + b
        cnt = np.bincount(key, minlength=S * B)
        nz = np.flatnonzero(cnt)
        E = nz.size
        emap = np.empty(S * B, np.intp)
        emap[nz] = np.arange(E)
        e = emap[key]                                              # entry of each light
        eseg, eb = np.divmod(nz, B)
        agg = np.empty((5, E))                                     # count, power, normal sum
        agg[0] = cnt[nz]
        agg[1] = np.bincount(e, phi, E)
        for j in range(3):
            agg[2 + j] = np.bincount(e, w[j], E)
        elo = np.full((3, E), np.inf, np.float32)
        ehi = np.full((3, E), -np.inf, np.float32)
        for j in range(3):
            np.minimum.at(elo[j], e, lo[j])
            np.maximum.at(ehi[j], e, hi[j])

        # Planes after each entry but a node's last: evaluated at every entry (sequential
        # repeats and shifted slices, no gathers), the last ones then set to inf.
        ne = np.bincount(eseg, minlength=S)
        en0 = _starts(ne)
        last = en0 + ne - 1
        cs = np.cumsum(agg, axis=1)
        before = cs[:, en0] - agg[:, en0]
        below = cs - np.repeat(before, ne, axis=1)
        above = np.repeat(cs[:, last] - before, ne, axis=1) - below
        off = big * eseg
        lo_b = np.minimum.accumulate(elo - off, axis=1) + off      # float64
        hi_b = np.maximum.accumulate(ehi + off, axis=1) - off
        lo_a = np.minimum.accumulate((elo + off)[:, ::-1], axis=1)[:, ::-1] - off
        hi_a = np.maximum.accumulate((ehi - off)[:, ::-1], axis=1)[:, ::-1] + off
        if k == 0:
            diag = hi_b[:, last] - lo_b[:, last]                   # the node's box
            max_ext = diag.max(axis=0)
            with np.errstate(divide="ignore", invalid="ignore"):
                unit = np.where(max_ext > 0, 1.0 / max_ext, 0.0)   # lengths in node extents
                kr = np.where(diag > 0, max_ext / diag, np.inf)    # (3, S)
                inv_phi = 1.0 / (cs[1, last] - before[1])
        u = np.repeat(unit, ne)
        eb_ = np.maximum(hi_b - lo_b, 0.0) * u
        ea_ = np.empty((3, E))
        np.maximum(hi_a[:, 1:] - lo_a[:, 1:], 0.0, out=ea_[:, :-1])
        ea_[:, -1] = 0.0
        ea_ *= u
        area_b = eb_[0] * eb_[1] + eb_[1] * eb_[2] + eb_[2] * eb_[0]
        area_a = ea_[0] * ea_[1] + ea_[1] * ea_[2] + ea_[2] * ea_[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            r_b = np.minimum(np.sqrt(below[2] ** 2 + below[3] ** 2 + below[4] ** 2) / below[0], 1.0)
            r_a = np.minimum(np.sqrt(above[2] ** 2 + above[3] ** 2 + above[4] ** 2) / above[0], 1.0)
        th_b = th_a = None
        if has_theta:
            eth = np.zeros(E, np.float32)
            np.maximum.at(eth, e, theta)
            t_off = 4.0 * eseg
            th_b = np.maximum.accumulate(eth + t_off) - t_off
            th_a = np.empty(E, np.float32)
            th_a[:-1] = (np.maximum.accumulate((eth - t_off)[::-1])[::-1] + t_off)[1:]
            th_a[-1] = 0.0
        with np.errstate(invalid="ignore", over="ignore"):
            ce = np.repeat(kr[k] * inv_phi, ne) * (below[1] * _m_omega_estimate(r_b, th_b) * area_b
                                                  + above[1] * _m_omega_estimate(r_a, th_a) * area_a)
        ce[last] = np.inf
        ce[np.isnan(ce)] = np.inf
        bc = np.minimum.reduceat(ce, en0)
        best_cost[k] = bc
        worst[k] = np.maximum.reduceat(np.where(np.isfinite(ce), ce, -1.0), en0)
        cand = np.flatnonzero(ce == bc[eseg])      # the first cheapest entry of each node
        cseg = eseg[cand]
        first = np.ones(cand.size, bool)
        first[1:] = cseg[1:] != cseg[:-1]
        best_b[k, cseg[first]] = eb[cand[first]]

    best_axis = np.argmin(best_cost, axis=0)
    cols = np.arange(S)
    ok = np.isfinite(best_cost[best_axis, cols]) & (worst.max(axis=0) > 0)
    thr = best_b[best_axis, cols]
    side = np.zeros(m, bool)
    ax_l, thr_l = best_axis[seg], thr[seg]
    for k in range(3):
        side |= (ax_l == k) & (bkt[k] > thr_l)
    return side, ok, np.argmax(ext_c, axis=0)

