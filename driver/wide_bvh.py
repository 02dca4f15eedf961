"""The device's BVH: the binary SAH tree of manylights.bvh collapsed to four children a node,
with triangles packed four to a leaf packet, so that one SIMD slab test checks four boxes and
one SIMD Woop test checks four triangles (Embree's BVH4 + triangle4 on CPUs; a binary tree
visited one box at a time leaves the vector units idle).

Layouts (mirrored by cl/types.cl, checked by tests/test_layouts.py)::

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

from .bvh import BVH, STACK_SIZE

WIDE_BVH_NODE_DTYPE = np.dtype([('bounds', '<f4', (3, 2, 4)), ('child', '<i4', (4,)),
                                ('pad', '<i4', (4,))])
TRIANGLE_PACKET_DTYPE = np.dtype([('v', '<f4', (3, 3, 4))])
assert WIDE_BVH_NODE_DTYPE.itemsize == 128 and TRIANGLE_PACKET_DTYPE.itemsize == 144

EMPTY_CHILD = -(2 ** 31)
MAX_LEAF_PACKETS = 8          # the leaf encoding's 3 bits of packet count
# The kernel's traversal stack (cl/bvh.cl WIDE_STACK_SIZE): the binary tree is at most
# STACK_SIZE - 2 deep, so the wide one at most STACK_SIZE / 2, and 3 entries a level + 1.
WIDE_STACK_SIZE = 3 * (STACK_SIZE // 2) + 1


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


def build_wide_bvh(bvh: BVH, triangles: np.ndarray) -> WideBVH:
    """Collapse `bvh` (built over `triangles`, (T, 3, 3)) and pack its leaves' triangles."""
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
    packets_of = (count[leaves] + 3) // 4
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

    tri32 = np.asarray(triangles, np.float32)
    # Padding lanes: the packet's first vertex, three times (lane 0 is never padding).
    fill = np.repeat(tri32[slot_triangle[0::4], 0], 4, axis=0)           # (slots, 3)
    slots = np.where((slot_triangle >= 0)[:, None, None],
                     tri32[np.maximum(slot_triangle, 0)], fill[:, None, :])
    packets = np.zeros(num_packets, TRIANGLE_PACKET_DTYPE)
    packets['v'] = slots.reshape(num_packets, 4, 3, 3).transpose(0, 2, 3, 1)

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


def build_emitter_bvh(triangles: np.ndarray, tri_light: np.ndarray):
    """A wide BVH over the emitting triangles only, and each of its slots' light (-1 for
    padding): the direct integrator's BSDF rays look for the nearest emitter in it first, and
    test the full scene for occlusion only up to that emitter, which most rays never reach."""
    from .bvh import build_bvh
    emitting = np.nonzero(np.asarray(tri_light) >= 0)[0]
    sub = np.asarray(triangles)[emitting]
    wide = build_wide_bvh(build_bvh(sub), sub)
    slot = wide.slot_triangle
    light = np.where(slot >= 0, np.asarray(tri_light)[emitting[np.maximum(slot, 0)]]
                     if emitting.size else -1, -1).astype(np.int32)
    return wide, light


def packets_of_node(count):
    return np.maximum((np.asarray(count) + 3) // 4, 1)
