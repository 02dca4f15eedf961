"""The device's BVH: the binary SAH tree of manylights.accel.bvh collapsed to four children a node,
with triangles packed four to a leaf packet, so that one SIMD slab test checks four boxes and
one SIMD Woop test checks four triangles (Embree's BVH4 + triangle4 on CPUs; a binary tree
visited one box at a time leaves the vector units idle).

Layouts (WIDE_BVH_NODE, TRIANGLE_PACKET below: the C typedefs are generated from them; checked
by tests/renderer/test_layouts.py)::

    typedef struct { float bounds[3][2][4]; int child[4]; int pad[4]; } WideBVHNode;  /* 128 B */
    typedef struct { float v[3][3][4]; } TrianglePacket;                             /* 144 B */

- ``bounds[axis][0 = min, 1 = max][k]`` is child k's box (the binary tree's node box, float32);
- ``child[k]``: >= 0, an interior node's index (node 0 is the root, always interior); < 0, a
  leaf, ``-1 - (first_packet * 8 + packets - 1)``; EMPTY_CHILD, no child in slot k;
- ``v[vertex][axis][lane]``: triangle slot ``4 * packet + lane``. A leaf of c triangles fills
  ceil(c / 4) packets; the lanes left over repeat one vertex three times, a triangle of zero
  area that the watertight test rejects (its determinant is exactly 0);
- per-triangle device arrays (material, light) are in slot order; ``slot_triangle`` maps a
  slot to the input triangle (-1 for padding).

Collapse: an interior node of the binary tree becomes a wide node whose children are its
grandchildren (a child that is a leaf stays a child). That halves the depth; the kernel's
stack needs 3 entries a level (4 children pushed, 1 popped) plus one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manylights.accel.bvh import BVH, STACK_SIZE
from manylights.constants import EMPTY_CHILD, WIDE_LEAF_PACKET_BITS, WIDE_STACK_SIZE
from manylights.renderer.layout import Struct

WIDE_BVH_NODE = Struct(
    "WideBVHNode",
    "The BVH, four children a node (manylights.accel.wide_bvh): child k's box is "
    "bounds[axis][0 = min, 1 = max][k], so one float4 slab test checks all four.", [
        ("bounds", "<f4", (3, 2, 4)),
        ("child", "<i4", (4,), ">= 0: an interior node; EMPTY_CHILD: none; other negative "
         "values: a leaf of packets, -1 - (first_packet << WIDE_LEAF_PACKET_BITS | packets - 1)"),
        ("pad", "<i4", (4,)),
    ])
TRIANGLE_PACKET = Struct(
    "TrianglePacket",
    "Four triangles, v[vertex][axis][lane], for one float4 Woop test; triangle 4 * packet + "
    "lane. Unused lanes hold a triangle of zero area (one vertex three times).", [
        ("v", "<f4", (3, 3, 4)),
    ])
WIDE_BVH_NODE_DTYPE = WIDE_BVH_NODE.dtype
TRIANGLE_PACKET_DTYPE = TRIANGLE_PACKET.dtype
assert WIDE_BVH_NODE_DTYPE.itemsize == 128 and TRIANGLE_PACKET_DTYPE.itemsize == 144

MAX_LEAF_PACKETS = 1 << WIDE_LEAF_PACKET_BITS   # the leaf encoding's bits of packet count
# The kernel's traversal stack: the binary tree is at most STACK_SIZE - 2 deep, so the wide
# one at most STACK_SIZE / 2, and 3 entries a level + 1.
assert WIDE_STACK_SIZE == 3 * (STACK_SIZE // 2) + 1

# For memory estimates (tracemalloc and buffer sizes on 10^4 .. 10^5 random triangles, rounded
# up): packet slots a triangle (leaves of up to four triangles are padded to whole packets)
# and wide nodes a triangle.
SLOTS_PER_TRIANGLE = 1.34
NODES_PER_TRIANGLE = 0.18


def estimated_slots(num_triangles: int) -> int:
    return int(SLOTS_PER_TRIANGLE * num_triangles)


def estimated_nodes(num_triangles: int) -> int:
    return int(NODES_PER_TRIANGLE * max(num_triangles, 1) + 1)


@dataclass
class WideBVH:
    nodes: np.ndarray          # WIDE_BVH_NODE_DTYPE
    packets: np.ndarray        # TRIANGLE_PACKET_DTYPE
    slot_triangle: np.ndarray  # (4 * packets,) int32: input triangle of each slot, -1: padding
    depth: int                 # most wide nodes from the root to a leaf's parent, minus one

    @property
    def num_slots(self) -> int:
        return int(self.slot_triangle.shape[0])


def leaf_ref(first_packet, packets):
    return -1 - (np.asarray(first_packet, np.int64) * MAX_LEAF_PACKETS + (np.asarray(packets) - 1))


PACKETS_PER_CHUNK = 1 << 16   # packets filled at a time (bounds the float32 temporaries)


def build_wide_bvh(bvh: BVH, triangles: np.ndarray, index: np.ndarray | None = None) -> WideBVH:
    """Collapse `bvh` and pack its leaves' triangles. `bvh` is built over `triangles`
    (T, 3, 3), or over triangles[index] when `index` is given (an emitter BVH reads the
    scene's vertices in place, without a copy of its own); slot_triangle indexes the set the
    BVH was built over."""
    nodes2 = bvh.nodes
    first = nodes2['first'].astype(np.int64)
    count = nodes2['count'].astype(np.int64)
    n2 = nodes2.shape[0]
    if bvh.empty:
        wide = np.zeros(1, WIDE_BVH_NODE_DTYPE)
        wide['child'] = EMPTY_CHILD
        return WideBVH(wide, np.zeros(1, TRIANGLE_PACKET_DTYPE),
                       np.full(4, -1, np.int32), 0)

    # Leaves -> packets, in node order (so the packets of a leaf are contiguous).
    is_leaf = count > 0
    leaves = np.nonzero(is_leaf)[0]
    packets_of = packets_of_node(count[leaves])
    if packets_of.max() > MAX_LEAF_PACKETS:
        raise ValueError(f"a leaf of {count[leaves].max()} triangles needs more than "
                         f"{MAX_LEAF_PACKETS} packets")
    packet_first = np.zeros(n2, np.int64)
    packet_first[leaves] = np.cumsum(packets_of) - packets_of
    num_packets = int(packets_of.sum())
    if num_packets * MAX_LEAF_PACKETS >= 2 ** 31 - 1:
        raise ValueError("too many triangles for the leaf encoding")
    leaf_of_tri = np.repeat(leaves, count[leaves])
    within = np.arange(leaf_of_tri.shape[0]) - np.repeat(np.cumsum(count[leaves]) - count[leaves],
                                                         count[leaves])
    slot_triangle = np.full(4 * num_packets, -1, np.int64)
    slot_triangle[4 * packet_first[leaf_of_tri] + within] = bvh.order[first[leaf_of_tri] + within]

    packets = np.zeros(num_packets, TRIANGLE_PACKET_DTYPE)
    for p0 in range(0, num_packets, PACKETS_PER_CHUNK):
        st = slot_triangle[4 * p0:4 * min(num_packets, p0 + PACKETS_PER_CHUNK)]
        src = st if index is None else np.where(st >= 0, np.asarray(index)[np.maximum(st, 0)], -1)
        tri = np.asarray(triangles[np.maximum(src, 0)], np.float32)      # (slots, 3, 3)
        # Padding lanes: the packet's first vertex, three times (lane 0 is never padding).
        fill = np.repeat(tri[0::4, 0], 4, axis=0)
        tri[src < 0] = fill[src < 0][:, None, :]
        packets['v'][p0:p0 + tri.shape[0] // 4] = tri.reshape(-1, 4, 3, 3).transpose(0, 2, 3, 1)

    # Interior nodes: breadth first; each takes its children's children.
    def slots_of(ids):
        """The (up to) four binary-tree nodes under each interior node in ids: (len, 4)."""
        c = np.stack([first[ids], first[ids] + 1], axis=1)                 # (n, 2)
        leafc = is_leaf[c]
        g0 = np.where(leafc, c, first[c])
        g1 = np.where(leafc, -1, first[c] + 1)
        return np.stack([g0[:, 0], g1[:, 0], g0[:, 1], g1[:, 1]], axis=1)  # -1: empty

    if is_leaf[0]:
        levels = [np.array([[0, -1, -1, -1]])]
    else:
        levels = []
        frontier = np.array([0])
        while frontier.size:
            s = slots_of(frontier)
            levels.append(s)
            frontier = s[(s >= 0) & ~is_leaf[np.maximum(s, 0)]]
    total = sum(level.shape[0] for level in levels)
    wide = np.zeros(total, WIDE_BVH_NODE_DTYPE)
    bmin = nodes2['bmin']
    bmax = nodes2['bmax']
    start = 0
    for level in levels:
        n = level.shape[0]
        valid = level >= 0
        ids = np.maximum(level, 0)
        inner = valid & ~is_leaf[ids]
        # The interior children of this level are the next level's nodes, in the same order.
        next_index = start + n + np.cumsum(inner.reshape(-1)).reshape(n, 4) - 1
        child = np.where(inner, next_index,
                         np.where(valid, leaf_ref(packet_first[ids], packets_of_node(count[ids])),
                                  EMPTY_CHILD))
        rows = wide[start:start + n]
        rows['child'] = child
        b = np.zeros((n, 3, 2, 4), np.float32)
        b[:, :, 0, :] = np.where(valid[:, None, :], bmin[ids].transpose(0, 2, 1), 0.0)
        b[:, :, 1, :] = np.where(valid[:, None, :], bmax[ids].transpose(0, 2, 1), 0.0)
        rows['bounds'] = b
        wide[start:start + n] = rows
        start += n
    depth = len(levels) - 1
    if 3 * (depth + 1) + 1 > WIDE_STACK_SIZE:   # cannot happen: the binary tree's depth is bounded
        raise RuntimeError(f"wide BVH depth {depth} overflows the device stack")
    return WideBVH(wide, packets, slot_triangle.astype(np.int32), depth)


def prune_bvh(bvh: BVH, triangles: np.ndarray, keep: np.ndarray) -> tuple[BVH, np.ndarray]:
    """The binary BVH of the triangles `keep` (a mask over `triangles`) cut out of `bvh`
    rather than built anew: leaves keep their kept triangles, boxes shrink to them (float32
    bounds, exact), empty subtrees go, and a node left with one child is replaced by it. No
    SAH build, so none of its temporaries (an emitter BVH of 2 x 10^6 light triangles built
    anew peaked at 845 B a light). Returns the BVH over triangles[kept] (its `order` indexes
    that subset) and `kept`, the input indices."""
    from manylights.accel.bvh import BVH_NODE_DTYPE, build_bvh, sah_cost
    keep = np.asarray(keep, bool)
    kept = np.nonzero(keep)[0]
    if bvh.empty or kept.size == 0:
        return build_bvh(np.zeros((0, 3, 3), np.float32)), kept
    nodes = bvh.nodes
    first = nodes['first'].astype(np.int64)
    count = nodes['count'].astype(np.int64)
    n = nodes.shape[0]
    is_leaf = count > 0
    # The kept triangles in BVH order; each leaf's are a run of them.
    keep_sorted = keep[bvh.order]
    positions = np.nonzero(keep_sorted)[0]
    kept_before = np.concatenate([[0], np.cumsum(keep_sorted)])
    kcount = np.zeros(n, np.int64)
    kfirst = np.zeros(n, np.int64)
    kcount[is_leaf] = kept_before[first[is_leaf] + count[is_leaf]] - kept_before[first[is_leaf]]
    kfirst[is_leaf] = kept_before[first[is_leaf]]
    bmin = np.full((n, 3), np.inf, np.float32)
    bmax = np.full((n, 3), -np.inf, np.float32)
    # Each kept triangle's float32 box, a chunk at a time (no copy of all their vertices).
    lo = np.empty((positions.size, 3), np.float32)
    hi = np.empty((positions.size, 3), np.float32)
    for c0 in range(0, positions.size, PACKETS_PER_CHUNK * 4):
        v = np.asarray(triangles[bvh.order[positions[c0:c0 + PACKETS_PER_CHUNK * 4]]], np.float32)
        lo[c0:c0 + v.shape[0]] = v.min(axis=1)
        hi[c0:c0 + v.shape[0]] = v.max(axis=1)
    leaves = np.nonzero(is_leaf & (kcount > 0))[0]
    leaves = leaves[np.argsort(kfirst[leaves])]                         # runs in order
    bmin[leaves] = np.minimum.reduceat(lo, kfirst[leaves], axis=0)
    bmax[leaves] = np.maximum.reduceat(hi, kfirst[leaves], axis=0)
    del lo, hi
    # Depth levels from the root; then children before parents: counts, boxes, and the node
    # each one stands for once one-child chains are skipped.
    levels = [np.array([0])]
    while True:
        inner = levels[-1][~is_leaf[levels[-1]]]
        if inner.size == 0:
            break
        levels.append(np.concatenate([first[inner], first[inner] + 1]))
    stands_for = np.arange(n)
    for level in reversed(levels):
        inner = level[~is_leaf[level]]
        c0, c1 = first[inner], first[inner] + 1
        kcount[inner] = kcount[c0] + kcount[c1]
        bmin[inner] = np.minimum(bmin[c0], bmin[c1])
        bmax[inner] = np.maximum(bmax[c0], bmax[c1])
        both = (kcount[c0] > 0) & (kcount[c1] > 0)
        stands_for[inner] = np.where(both, inner, np.where(kcount[c0] > 0, stands_for[c0],
                                                           stands_for[c1]))
    # The pruned tree, breadth first, siblings adjacent.
    old_ids = [np.array([stands_for[0]])]
    new_first = []
    start = 1
    while True:
        level = old_ids[-1]
        inner = ~is_leaf[level]
        kids = np.stack([stands_for[first[level[inner]]], stands_for[first[level[inner]] + 1]],
                        axis=1).reshape(-1)
        nf = np.zeros(level.size, np.int64)
        nf[inner] = start + 2 * np.arange(int(inner.sum()))
        new_first.append(nf)
        if kids.size == 0:
            break
        old_ids.append(kids)
        start += kids.size
    ids = np.concatenate(old_ids)
    out = np.zeros(ids.size, BVH_NODE_DTYPE)
    out['bmin'], out['bmax'] = bmin[ids], bmax[ids]
    leaf = is_leaf[ids]
    out['first'] = np.where(leaf, kfirst[ids], np.concatenate(new_first))
    out['count'] = np.where(leaf, kcount[ids], 0)
    subset = np.full(keep.shape[0], -1, np.int64)
    subset[kept] = np.arange(kept.size)
    order = subset[bvh.order[positions]].astype(np.int32)
    return BVH(out, order, sah_cost(out), len(old_ids) - 1, False), kept


def slot_values(slot_triangle: np.ndarray, values: np.ndarray, fill: int) -> np.ndarray:
    """A per-triangle int array (of the set slot_triangle indexes) laid out by packet slot,
    `fill` in the padding slots (which are never hit: their triangles have no area)."""
    values = np.asarray(values, np.int32)
    if values.size == 0:
        return np.full(slot_triangle.shape, fill, np.int32)
    return np.where(slot_triangle >= 0, values[np.maximum(slot_triangle, 0)], fill).astype(np.int32)


def build_emitter_bvh(triangles: np.ndarray, tri_light: np.ndarray, bvh: BVH):
    """A wide BVH over the emitting triangles only, cut out of the scene's `bvh`
    (prune_bvh), and each of its slots' light (-1 for padding): the direct integrator's BSDF
    rays look for the nearest emitter in it first, and test the full scene for occlusion only
    up to that emitter, which most rays never reach."""
    tri_light = np.asarray(tri_light)
    binary, kept = prune_bvh(bvh, triangles, tri_light >= 0)
    wide = build_wide_bvh(binary, triangles, kept)
    return wide, slot_values(wide.slot_triangle, tri_light[kept], -1)


def packets_of_node(count):
    return np.maximum((np.asarray(count) + 3) // 4, 1)
