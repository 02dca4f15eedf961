"""A bounding volume hierarchy over triangles, built on the host with numpy for the device.

Layout (mirrors the OpenCL struct, 32 bytes a node)::

    typedef struct { float bmin[3]; int first; float bmax[3]; int count; } BVHNode;

- node 0 is the root;
- interior node: ``count == 0``, ``first`` is the index of its left child and the right child is
  ``first + 1`` (siblings are stored adjacently);
- leaf: ``count > 0`` triangles, the ``first`` of which is at index ``first`` of the *reordered*
  triangle array ``triangles[bvh.order]``;
- bounds are float32 and computed from the float32-cast vertices (min/max are exact), so a box
  contains exactly the triangles the device sees; every child box lies inside its parent's;
- an empty scene gives one node with bmin=+inf, bmax=-inf, first=0, count=0 and ``BVH.empty``;
  count 0 would read as "interior", so the device must not traverse when there are no triangles.

Builder: binned SAH (Wald, "On fast construction of SAH-based bounding volume hierarchies", 2007),
costs 1 per traversal step and 1 per triangle test. It works *level by level*: every node of a
level is processed at once, with per-triangle arrays grouped by node (each node owns a contiguous
run of the "active" arrays and of the final triangle order). The only Python loops are over
levels, axes, box coordinates and chunks of nodes; never over triangles or single nodes.

Also here: a small numpy reference for tests, ``intersect_brute`` (closest hit by brute force)
and ``traverse_closest`` (a plain single-ray traversal of the node array, as the kernel does it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BVH_NODE_DTYPE = np.dtype([('bmin', '<f4', (3,)), ('first', '<i4'),
                           ('bmax', '<f4', (3,)), ('count', '<i4')])
assert BVH_NODE_DTYPE.itemsize == 32

MAX_LEAF_CAP = 16     # a node with more triangles is always split, even if SAH prefers a leaf
STACK_SIZE = 64       # the kernel's fixed traversal stack; the tree's depth must stay below it
_DEPTH_LIMIT = STACK_SIZE - 1   # leaves are kept at depth <= _DEPTH_LIMIT - 1 (see _build)
# Host bytes the build peaks at per triangle, its level-by-level arrays (tracemalloc on 10^4 ..
# 10^5 random triangles, rounded up): manylights.renderer.memory's estimate.
BUILD_PEAK_BYTES_PER_TRIANGLE = 1000
_SEG_CHUNK = 1 << 15  # nodes binned together at most (bounds the (node, axis, bin) arrays)
_TRI_CHUNK = 1 << 20  # triangles binned together, soft limit (one big node may exceed it)


@dataclass
class BVH:
    nodes: np.ndarray  # BVH_NODE_DTYPE, shape (num_nodes,)
    order: np.ndarray  # (T,) int32: reordered triangle i is input triangle order[i]
    sah_cost: float    # SAH cost (traversal 1, triangle test 1, areas relative to the root's)
    depth: int         # most edges from the root to a leaf (< STACK_SIZE; at most 62)
    empty: bool        # no triangles: do not traverse

    @property
    def num_nodes(self) -> int:
        return int(self.nodes.shape[0])


def _half_area(lo, hi):
    """Half the surface area of boxes given as (..., 3) corners, in float64 (0 for empty boxes)."""
    e = np.maximum(np.asarray(hi, np.float64) - lo, 0.0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def sah_cost(nodes: np.ndarray) -> float:
    """SAH cost of a tree in BVH_NODE_DTYPE layout: sum over interior nodes of A(n) plus sum over
    leaves of count * A(n), divided by A(root). If the root's area is 0 (all triangles on one
    axis-parallel segment or point) every node counts with weight 1."""
    if nodes.shape[0] == 0 or (nodes.shape[0] == 1 and nodes['count'][0] == 0):
        return 0.0
    area = _half_area(nodes['bmin'], nodes['bmax'])
    weight = np.where(nodes['count'] > 0, nodes['count'], 1).astype(np.float64)
    if area[0] == 0.0:
        return float(weight.sum())
    return float((weight * area).sum() / area[0])


def _as_triangles(triangles) -> np.ndarray:
    tri = np.asarray(triangles)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape (T, 3, 3), got {tri.shape}")
    if tri.shape[0] >= 2 ** 30:   # node indices (< 2 T) must fit the int32 of the layout
        raise ValueError(f"too many triangles for int32 node indices: {tri.shape[0]}")
    with np.errstate(over='ignore'):   # overflow is reported below
        tri = tri.astype(np.float32)
        if not np.isfinite(tri).all():
            raise ValueError("triangle vertices must be finite (after the cast to float32)")
        if tri.size and not np.isfinite(tri.max(axis=(0, 1)) - tri.min(axis=(0, 1))).all():
            raise ValueError("the scene's extent overflows float32")
    return tri


def _bit_length(q: np.ndarray) -> np.ndarray:
    """Number of bits of each non-negative integer (0 -> 0), i.e. ceil(log2(q + 1))."""
    return np.frexp(q.astype(np.float64))[1]


def build_bvh(triangles: np.ndarray, max_leaf_size: int = 4, bins: int = 16) -> BVH:
    """Build a binned-SAH BVH over triangles (T, 3, 3) (float32 or float64 vertices).

    A node becomes a leaf when it holds at most ``max_leaf_size`` triangles, or at most
    max(MAX_LEAF_CAP, max_leaf_size) and no split is cheaper than the leaf. Larger nodes are
    split at the best of ``bins`` - 1 candidate planes per axis; when all their centroids
    coincide (no plane separates them) or the depth budget runs short, at the centroid median.
    """
    if max_leaf_size < 1:
        raise ValueError("max_leaf_size must be >= 1")
    if bins < 2:
        raise ValueError("bins must be >= 2")
    tri = _as_triangles(triangles)
    if tri.shape[0] == 0:
        nodes = np.zeros(1, BVH_NODE_DTYPE)
        nodes['bmin'] = np.inf
        nodes['bmax'] = -np.inf
        return BVH(nodes, np.zeros(0, np.int32), 0.0, 0, True)
    nodes, order, depth = _build(tri, max_leaf_size, bins)
    if depth >= STACK_SIZE:   # cannot happen with the depth budget of _build
        raise RuntimeError(f"BVH depth {depth} exceeds the device stack of {STACK_SIZE}")
    return BVH(nodes, order, sah_cost(nodes), depth, False)


def _build(tri, max_leaf_size, bins):
    T = tri.shape[0]
    cap = max(MAX_LEAF_CAP, max_leaf_size)
    lo = tri.min(axis=1)
    hi = tri.max(axis=1)
    # Active per-triangle data, one row per quantity (structure of arrays) so one np.take moves
    # everything: rows 0-5 the box as (lo, -hi) (a single minimum-reduction unions both corners),
    # rows 6-8 the box centre. a_tri is the input index.
    a_tri = np.arange(T, dtype=np.int32)
    a_dat = np.concatenate([lo.T, -hi.T, 0.5 * lo.T + 0.5 * hi.T])   # (9, n); no overflow
    # Active nodes ("segments"), in the order of their triangles' runs in the active arrays.
    s_count = np.array([T], np.int64)   # triangles
    s_node = np.array([0], np.int64)    # node index
    s_first = np.array([0], np.int64)   # offset of its triangles in the final order

    nodes = np.zeros(2 * T - 1, BVH_NODE_DTYPE)   # a full binary tree with <= T leaves
    order = np.empty(T, np.int32)
    num_nodes = 1
    depth = 0
    level = 0

    def starts(counts):
        return np.concatenate([[0], np.cumsum(counts)[:-1]])

    def emit_leaves(leaf, s_start, a_seg):
        """Make segments `leaf` leaves and write their triangles to their final place."""
        nonlocal depth
        n_idx = s_node[leaf]
        nodes['first'][n_idx] = s_first[leaf]
        nodes['count'][n_idx] = s_count[leaf]
        t_idx = np.flatnonzero(leaf[a_seg])
        order[t_idx + (s_first - s_start)[a_seg[t_idx]]] = a_tri[t_idx]
        if n_idx.size:
            depth = level

    while True:
        s_start = starts(s_count)
        a_seg = np.repeat(np.arange(s_count.size), s_count)

        # Node bounds (exact float32 min/max over the node's triangles).
        s_box = np.minimum.reduceat(a_dat[:6], s_start, axis=1)      # (6, S)
        nodes['bmin'][s_node] = s_box[:3].T
        nodes['bmax'][s_node] = -s_box[3:].T

        # Small nodes are leaves without further ado; drop them before binning.
        small = s_count <= max_leaf_size
        if small.any():
            emit_leaves(small, s_start, a_seg)
            keep = ~small[a_seg]
            a_tri, a_dat = a_tri[keep], np.compress(keep, a_dat, axis=1)
            big = ~small
            s_count, s_node, s_first, s_box = s_count[big], s_node[big], s_first[big], s_box[:, big]
            if not s_count.size:
                break
            s_start = starts(s_count)
            a_seg = np.repeat(np.arange(s_count.size), s_count)
        S, n = s_count.size, a_tri.size
        a_box, a_cen = a_dat[:6], a_dat[6:]

        c_min = np.minimum.reduceat(a_cen, s_start, axis=1)          # (3, S)
        c_max = np.maximum.reduceat(a_cen, s_start, axis=1)
        side = np.empty(n, bool)     # True: the triangle goes to the right child
        best_cost = np.empty(S)      # sum over the children of count * half area
        for s0, s1 in _chunks(s_start, s_count):
            t0, t1 = s_start[s0], s_start[s1 - 1] + s_count[s1 - 1]
            side[t0:t1], best_cost[s0:s1] = _best_splits(
                a_cen[:, t0:t1], a_box[:, t0:t1], a_seg[t0:t1] - s0, s_count[s0:s1],
                s_box[:, s0:s1], c_min[:, s0:s1], c_max[:, s0:s1], bins)

        # Leaf or split. Depth budget: a median split at least halves a node, so a node of N
        # triangles reaches leaves (<= cap) after `need` more levels. Once level + need + 1
        # reaches _DEPTH_LIMIT, nodes are split at the median; since the parent was not forced,
        # level + need <= _DEPTH_LIMIT - 1, which bounds the depth of every leaf.
        need = _bit_length(-(-s_count // cap) - 1)
        forced = level + need + 1 >= _DEPTH_LIMIT
        valid = np.isfinite(best_cost)
        area = _half_area(s_box[:3].T, -s_box[3:].T)
        sah_better = valid & (area + best_cost < s_count * area)   # 1 + cost/A < N, times A
        leaf = (s_count <= cap) & (forced | ~sah_better)
        median = ~leaf & (forced | ~valid)
        split = ~leaf
        emit_leaves(leaf, s_start, a_seg)
        if not split.any():
            break

        if median.any():
            # Sort the triangles of each such node by centroid on its widest centroid axis (all
            # coincide: any order) and split at the half.
            axis = np.argmax(c_max - c_min, axis=0)
            t_med = np.flatnonzero(median[a_seg])
            key = a_cen[axis[a_seg[t_med]], t_med]
            perm = t_med[np.lexsort((key, a_seg[t_med]))]   # stays within each node's run
            a_tri[t_med], a_dat[:, t_med] = a_tri[perm], a_dat[:, perm]
            side[t_med] = t_med - s_start[a_seg[t_med]] >= s_count[a_seg[t_med]] // 2

        # Partition the split nodes: children get adjacent node indices, the triangles of each
        # node are stably reordered left-then-right (no sort: ranks from prefix sums), and the
        # triangles of the new leaves drop out.
        n_left = np.bincount(a_seg[~side], minlength=S)
        split_nodes = s_node[split]
        child0 = num_nodes + 2 * np.arange(split_nodes.size)
        nodes['first'][split_nodes] = child0
        num_nodes += 2 * split_nodes.size

        c_count = np.stack([n_left[split], s_count[split] - n_left[split]], axis=1).ravel()
        c_start = starts(c_count)
        # Destination of a triangle = (lefts / rights before it in the whole array) + an offset
        # per (segment, side) that turns that into the rank within its node plus the child start.
        lefts_before = np.cumsum(~side) - ~side
        rights_before = np.arange(n) - lefts_before
        off = np.zeros((S, 2), np.int64)
        off[split, 0] = c_start[0::2] - lefts_before[s_start[split]]
        off[split, 1] = c_start[1::2] - rights_before[s_start[split]]
        t_idx = np.flatnonzero(split[a_seg])
        side_k = side[t_idx]
        dest = np.where(side_k, rights_before[t_idx], lefts_before[t_idx])
        dest += off.reshape(-1)[2 * a_seg[t_idx] + side_k]
        src = np.empty(t_idx.size, np.int64)
        src[dest] = t_idx
        a_tri, a_dat = a_tri[src], np.take(a_dat, src, axis=1)

        s_first = np.stack([s_first[split], s_first[split] + n_left[split]], axis=1).ravel()
        s_node = np.stack([child0, child0 + 1], axis=1).ravel()
        s_count = c_count
        level += 1

    return nodes[:num_nodes], order, depth


def _chunks(s_start, s_count):
    """Split the segments into runs of at most _SEG_CHUNK segments and about _TRI_CHUNK tris."""
    S = s_count.size
    s0 = 0
    while s0 < S:
        s1 = int(np.searchsorted(s_start, s_start[s0] + _TRI_CHUNK, side='left'))
        s1 = min(S, s0 + _SEG_CHUNK, max(s1, s0 + 1))
        yield s0, s1
        s0 = s1


def _best_splits(cen, box, seg, count, s_box, c_min, c_max, bins):
    """Binned SAH over a chunk of segments.

    cen (3, m), box (6, m) as (lo, -hi), seg (m,) chunk-local segment of each triangle (sorted),
    count (S,), s_box (6, S) node boxes, c_min / c_max (3, S) centroid bounds. Returns side (m,)
    bool (right of the best plane) and cost (S,) float64 (min over planes of N_L A_L + N_R A_R,
    half areas; inf where no plane separates the centroids).
    """
    S = count.size
    # Bin of each centroid per axis. Extent 0 puts everything in bin 0; a scale that overflows
    # float32 is capped, and so is the product (before the integer cast). Rounding does not
    # matter: a triangle's bin is computed once and used both for the SAH and the partition.
    ext = c_max - c_min
    with np.errstate(divide='ignore', over='ignore'):
        scale = np.where(ext > 0, np.minimum(bins / ext, np.finfo(np.float32).max), 0)
    scale = scale.astype(np.float32)
    x = cen - np.repeat(c_min, count, axis=1)    # repeat == c_min[:, seg], seg being sorted
    with np.errstate(over='ignore'):
        x *= np.repeat(scale, count, axis=1)
    np.minimum(x, bins - 1, out=x)
    b = x.astype(np.intp)                                         # (3, m)

    # Per (axis, bin, segment) counts and boxes; bins lead the segment axis so that the scans
    # below are a few whole-array operations per bin (np.ufunc.accumulate along a short axis
    # is ~5x slower).
    b_count = np.empty((3, bins, S), np.int64)
    b_box = np.empty((3, 6, bins, S), np.float32)
    for axis in range(3):
        key = b[axis] * S + seg
        b_count[axis] = np.bincount(key, minlength=bins * S).reshape(bins, S)
        # Unbuffered reductions into bins: on numpy 2.x faster than argsort + reduceat
        # (measured ~16 ms vs ~90 ms for 1M triangles x 6 coordinates).
        for k in range(6):
            target = b_box[axis, k].reshape(-1)   # a view: the slab is contiguous
            target.fill(np.inf)
            np.minimum.at(target, key, box[k])

    # Plane p (1..bins-1) puts bins [0, p) left and [p, bins) right; index p - 1 below.
    left = np.empty((3, 6, bins - 1, S), np.float32)
    right = np.empty((3, 6, bins - 1, S), np.float32)
    n_left = np.empty((3, bins - 1, S), np.int64)
    left[:, :, 0], right[:, :, -1], n_left[:, 0] = b_box[:, :, 0], b_box[:, :, -1], b_count[:, 0]
    for p in range(1, bins - 1):
        np.minimum(left[:, :, p - 1], b_box[:, :, p], out=left[:, :, p])
        np.add(n_left[:, p - 1], b_count[:, p], out=n_left[:, p])
        q = bins - 2 - p
        np.minimum(right[:, :, q + 1], b_box[:, :, q + 1], out=right[:, :, q])
    n_right = count - n_left                                      # (3, bins - 1, S)
    # Costs in float32 with lengths measured in units of the node's largest extent, so that
    # areas stay in [0, 3] whatever the scene's scale (no overflow) and float32 suffices.
    node_ext = (-s_box[3:] - s_box[:3]).max(axis=0).astype(np.float64)   # finite: checked
    unit = (1 / np.maximum(node_ext, np.finfo(np.float32).tiny)).astype(np.float32)
    cost = (n_left.astype(np.float32) * _half_area6(left, unit)
            + n_right.astype(np.float32) * _half_area6(right, unit))
    cost[(n_left == 0) | (n_right == 0)] = np.inf

    flat = cost.reshape(3 * (bins - 1), S)
    best = np.argmin(flat, axis=0)
    best_cost = flat[best, np.arange(S)].astype(np.float64) / np.square(unit, dtype=np.float64)
    best_axis, best_plane = np.divmod(best, bins - 1)
    side = np.choose(np.repeat(best_axis, count), b) > np.repeat(best_plane, count)
    return side, best_cost


def _half_area6(box6, unit):
    """Half areas (float32, 0 for empty boxes) of boxes (3, 6, P, S) stored as (lo, -hi) along
    axis 1, lengths multiplied by unit (S,)."""
    e = -box6[:, 3:] - box6[:, :3]
    np.maximum(e, 0, out=e)
    e *= unit
    return e[:, 0] * e[:, 1] + e[:, 1] * e[:, 2] + e[:, 2] * e[:, 0]


# ---------------------------------------------------------------------------------------------
# Reference intersection and traversal, for tests (clarity over speed).

def _moller_trumbore(o, d, v0, e1, e2, tmin, tmax):
    """Ray/triangle hit distances, broadcasting rays (..., 3) against triangles (..., 3); inf on
    a miss. Written component-wise so that a pair gives the same bits in every batch shape."""
    def cross(a, b):
        return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                         a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                         a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)

    def dot(a, b):
        return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]

    with np.errstate(divide='ignore', invalid='ignore'):
        p = cross(d, e2)
        det = dot(e1, p)
        inv = 1.0 / det
        s = o - v0
        u = dot(s, p) * inv
        q = cross(s, e1)
        v = dot(d, q) * inv
        t = dot(e2, q) * inv
        hit = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= tmin) & (t <= tmax)
    return np.where(hit, t, np.inf)


def _edges(triangles):
    tri = np.asarray(triangles, np.float64)
    return tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]


def intersect_brute(triangles, origins, dirs, tmin=0.0, tmax=np.inf, chunk_elems=1 << 22):
    """Closest hit of each ray against every triangle (float64 Möller–Trumbore).

    triangles (T, 3, 3); origins, dirs (R, 3); tmin, tmax scalars or (R,). Returns t (R,) float64
    (inf on a miss) and tri_index (R,) int64 into `triangles` (-1 on a miss). Rays are processed
    in chunks of about `chunk_elems` ray-triangle pairs to bound memory.
    """
    v0, e1, e2 = _edges(triangles)
    o = np.asarray(origins, np.float64).reshape(-1, 3)
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    R, T = o.shape[0], v0.shape[0]
    tmin = np.broadcast_to(np.asarray(tmin, np.float64), (R,))
    tmax = np.broadcast_to(np.asarray(tmax, np.float64), (R,))
    t_best = np.full(R, np.inf)
    i_best = np.full(R, -1, np.int64)
    if T == 0:
        return t_best, i_best
    step = max(1, chunk_elems // T)
    for r0 in range(0, R, step):
        r = slice(r0, r0 + step)
        t = _moller_trumbore(o[r, None], d[r, None], v0, e1, e2, tmin[r, None], tmax[r, None])
        i = np.argmin(t, axis=1)
        t_best[r] = t[np.arange(t.shape[0]), i]
        i_best[r] = np.where(np.isfinite(t_best[r]), i, -1)
    return t_best, i_best


def traverse_closest(bvh: BVH, triangles_reordered, origin, dir, tmin=0.0, tmax=np.inf):
    """Closest hit of one ray by walking `bvh.nodes` the way the kernel does (fixed stack: visit
    the nearer child, push the farther one). `triangles_reordered` is triangles[bvh.order].
    Returns (t, index into triangles_reordered), or (inf, -1) on a miss."""
    if bvh.empty:
        return np.inf, -1
    v0, e1, e2 = _edges(triangles_reordered)
    o = np.asarray(origin, np.float64)
    d = np.asarray(dir, np.float64)
    with np.errstate(divide='ignore'):
        inv_d = 1.0 / d
    nodes = bvh.nodes
    bmin = nodes['bmin'].astype(np.float64)
    bmax = nodes['bmax'].astype(np.float64)
    first, count = nodes['first'], nodes['count']

    def box_hit(i, t_far):
        """Entry distance into the boxes of nodes i (array), inf where missed."""
        with np.errstate(invalid='ignore'):   # 0 * inf when the origin lies on a slab plane
            t0 = (bmin[i] - o) * inv_d
            t1 = (bmax[i] - o) * inv_d
        near = np.fmax(np.nanmax(np.fmin(t0, t1), axis=-1, initial=-np.inf), tmin)
        far = np.fmin(np.nanmin(np.fmax(t0, t1), axis=-1, initial=np.inf), t_far)
        # Slack of a few ulps so that rounding cannot reject a flat box that is hit (far = -inf,
        # a miss, gives NaN here, which compares False: still a miss).
        with np.errstate(invalid='ignore'):
            return np.where(near <= far + 1e-12 * np.abs(far), near, np.inf)

    t_best, i_best = float(tmax), -1
    if not np.isfinite(box_hit(np.array([0]), t_best)[0]):
        return np.inf, -1
    stack = []
    node = 0
    while True:
        if count[node] > 0:
            f, c = int(first[node]), int(count[node])
            t = _moller_trumbore(o, d, v0[f:f + c], e1[f:f + c], e2[f:f + c], tmin, t_best)
            k = int(np.argmin(t))
            if t[k] < np.inf and (i_best < 0 or t[k] < t_best):
                t_best, i_best = float(t[k]), f + k
            node = -1
        else:
            children = np.array([first[node], first[node] + 1])
            near = box_hit(children, t_best)
            hit = np.isfinite(near)
            if hit.all():
                a, b = (0, 1) if near[0] <= near[1] else (1, 0)
                stack.append((int(children[b]), float(near[b])))
                assert len(stack) <= STACK_SIZE, "traversal stack overflow"
                node = int(children[a])
            elif hit.any():
                node = int(children[int(np.argmax(hit))])
            else:
                node = -1
        while node < 0 and stack:
            cand, t_near = stack.pop()
            if t_near <= t_best:   # skip subtrees behind the closest hit so far
                node = cand
        if node < 0:
            break
    return (t_best, i_best) if i_best >= 0 else (np.inf, -1)
