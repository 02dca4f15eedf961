"""learned: visibility-aware light selection, learned during the render from the shadow rays'
actual outcomes (cl/lights/learned.cl samples with it).

What is learned. The lights are split into groups by a cut of the light tree (every node at
depth `cut_depth`, and the leaves above it): at most `max_groups` groups of nearby lights.
Shading points are binned into cells of a hashed grid over position and the normal's
dominant axis (the two faces of a wall fall in different cells). For every (cell, group) the
device adds up, in fixed point, the luminance of every next-event estimate whose light came
from that group: an unbiased estimate of the group's contribution at the cell, shadow rays
included, whatever distribution chose it. From these sums the host makes each cell's table:
the probability of a group proportional to its estimated contribution.

How it samples. At a point of a trained cell, the group comes from the cell's table with
probability 1 - DEFENSIVE_SHARE and from the visibility-blind tree otherwise; the light within
the group is always the tree's choice. So

    pmf(light) = (DEFENSIVE_SHARE * p_tree(group) + (1 - DEFENSIVE_SHARE) * q_cell(group))
                 * p_tree(light | group),

positive for every light the tree gives a positive pmf (every light that can contribute),
whatever was learned: the estimator stays unbiased, and `pmf` is exact, so MIS works. An
untrained cell samples exactly as `tree`.

Reproducibility. The table used for sample index s is made from the samples of indices below
the largest power of two <= s (none for s = 0): updates at fixed indices 1, 2, 4, 8, ...,
from integer sums, whose order of addition does not matter. So an image depends only on
(scene, options, seed, spp), never on the pass size or on which process rendered what.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Share of the group choice left to the visibility-blind tree (see the module's doc): the
# bound on the variance lost where learning is wrong is 1 / DEFENSIVE_SHARE times the tree's.
DEFENSIVE_SHARE = 0.25
MAX_GROUPS = 256
CELLS = 1 << 14
# Cells along the scene's longest side.
GRID_RESOLUTION = 128
# Group probabilities are k / 2^TABLE_BITS (cl/lights/learned.cl's fixed-point pick).
TABLE_BITS = 31
# Fixed point of the statistics: luminance * 2^STAT_FRACTION_BITS, each sample's term at most
# 2^STAT_MAX_BITS, so that 2^(63 - STAT_MAX_BITS) samples of a cell cannot overflow a sum.
STAT_FRACTION_BITS = 20
STAT_MAX_BITS = 44
# A cell's table is made once it has at least this many samples.
MIN_CELL_SAMPLES = 4


@dataclass
class LearnedLayout:
    """The groups (a cut of the light tree) and the grid of cells."""
    cut_depth: int
    group_node: np.ndarray    # (G,) int32: the tree node of each group
    group_trail: np.ndarray   # (G,) uint64: the path from the root to it (bit d: depth d)
    light_group: np.ndarray   # (N,) int32: each light's group, -1 where not in the tree
    cells: int
    grid: np.ndarray          # (4,) float32: the grid's origin (x, y, z) and 1 / cell size

    @property
    def num_groups(self) -> int:
        return int(self.group_node.shape[0])

    @property
    def table_entries(self) -> int:
        return self.cells * (self.num_groups + 1)

    def nbytes(self) -> int:
        """Device bytes: the tables (uint32), the sums (uint64), counts, groups, the grid."""
        g = self.num_groups
        return int(self.cells * ((g + 1) * 4 + g * 8 + 8) + g * 12
                   + self.light_group.nbytes + 16)


def node_depths(nodes: np.ndarray) -> np.ndarray:
    """(num_nodes,) int: edges from the root (siblings adjacent, as lights.tree lays them)."""
    depth = np.zeros(len(nodes), np.int64)
    level = np.array([0])
    d = 0
    while level.size:
        depth[level] = d
        interior = level[nodes["is_leaf"][level] == 0]
        first = nodes["child"][interior].astype(np.int64)
        level = np.concatenate([first, first + 1]) if first.size else first
        d += 1
    return depth


def choose_cut_depth(depths: np.ndarray, is_leaf: np.ndarray, max_groups: int) -> int:
    """The deepest even depth whose cut (nodes at that depth, leaves above it) has at most
    max_groups nodes. Even, because the tree's descent takes two levels a step
    (cl/lights/tree.cl): a descent resumed at a cut node makes the very choices the root's
    descent makes there."""
    best = 0
    for d in range(0, int(depths.max()) + 2, 2):
        size = int(np.count_nonzero(depths == d) + np.count_nonzero(is_leaf & (depths < d)))
        if size > max_groups:
            break
        best = d
        if not np.any(depths > d):
            break
    return best


def build_layout(tree, bounds_min, bounds_max, max_groups: int = MAX_GROUPS,
                 cells: int = CELLS, resolution: int = GRID_RESOLUTION) -> LearnedLayout:
    """The learned estimator's groups from a LightTree (lights.tree) and its grid over the
    box [bounds_min, bounds_max] of the scene."""
    if cells & (cells - 1) or cells < 1:
        raise ValueError(f"cells must be a power of two (got {cells})")
    nodes = tree.nodes
    depths = node_depths(nodes)
    is_leaf = nodes["is_leaf"] != 0
    cut = choose_cut_depth(depths, is_leaf, max_groups)
    in_cut = (depths == cut) | (is_leaf & (depths < cut))
    group_node = np.flatnonzero(in_cut).astype(np.int32)
    group_of_node = np.full(len(nodes), -1, np.int64)
    group_of_node[group_node] = np.arange(len(group_node))
    # Trails of the cut nodes, and each light's group, from the lights' own trails.
    trails = tree.trails
    n = len(trails)
    light_group = np.full(n, -1, np.int32)
    group_trail = np.zeros(len(group_node), np.uint64)
    in_tree = (trails >> np.uint64(63)) == 0
    idx = np.flatnonzero(in_tree)
    node = np.zeros(idx.size, np.int64)
    t = trails[idx]
    for d in range(cut):
        interior = nodes["is_leaf"][node] == 0
        bit = ((t >> np.uint64(d)) & np.uint64(1)).astype(np.int64)
        node = np.where(interior, nodes["child"][node].astype(np.int64) + bit, node)
    g = group_of_node[node]
    assert np.all(g >= 0), "every light in the tree lies below one cut node"
    light_group[idx] = g
    mask = np.uint64((1 << cut) - 1) if cut else np.uint64(0)
    group_trail[g] = t & mask
    lo = np.asarray(bounds_min, np.float64)
    hi = np.asarray(bounds_max, np.float64)
    extent = float(np.max(hi - lo)) if np.all(np.isfinite(hi - lo)) else 0.0
    cell = extent / resolution if extent > 0 else 1.0
    grid = np.array([lo[0], lo[1], lo[2], 1.0 / cell], np.float32)
    return LearnedLayout(cut, group_node, group_trail, light_group, cells, grid)


def learning_boundaries(spp: int) -> list[int]:
    """The sample indices at which the tables are made anew: 1, 2, 4, ... below spp."""
    out, b = [], 1
    while b < spp:
        out.append(b)
        b *= 2
    return out


def split_at_boundaries(sample0: int, count: int) -> list[tuple[int, int]]:
    """A pass of samples sample0 .. sample0 + count - 1 cut where a table changes, as
    (first, count) pieces."""
    out = []
    end = sample0 + count
    s = sample0
    while s < end:
        nxt = 1 if s == 0 else 1 << s.bit_length()   # the next power of two above s
        e = min(end, nxt)
        out.append((s, e - s))
        s = e
    return out


def make_tables(sums: np.ndarray, counts: np.ndarray, min_samples: int = MIN_CELL_SAMPLES
                ) -> np.ndarray:
    """(cells, G + 1) uint32 cumulative tables from the fixed-point sums (cells, G) and the
    samples per cell (cells,): entry g + 1 - entry g is group g's probability times
    2^TABLE_BITS, proportional to its summed contribution; a group with a positive sum gets
    at least 1 (it is never made impossible by rounding). A cell with fewer than min_samples
    samples, or nothing seen, is all zeros: untrained (the device samples it as the tree)."""
    sums = np.asarray(sums, np.uint64)
    cells, g = sums.shape
    total = 1 << TABLE_BITS
    out = np.zeros((cells, g + 1), np.uint32)
    s = sums.astype(np.float64)
    row = s.sum(axis=1)
    trained = (np.asarray(counts) >= min_samples) & (row > 0)
    if not np.any(trained):
        return out
    s = s[trained]
    share = s / row[trained, None]
    k = np.floor(share * (total - g)).astype(np.int64)
    k[(s > 0) & (k == 0)] = 1
    # The remainder (at most g units: floor's losses) goes to each row's largest group, so
    # every row sums to 2^TABLE_BITS exactly.
    rest = total - k.sum(axis=1)
    k[np.arange(len(k)), np.argmax(s, axis=1)] += rest
    assert np.all(k >= 0) and np.all(k.sum(axis=1) == total)
    out[trained, 1:] = np.cumsum(k, axis=1).astype(np.uint32)
    return out


def table_pmf(tables: np.ndarray) -> np.ndarray:
    """(cells, G) float64 group probabilities of the tables (0 rows where untrained)."""
    return np.diff(tables.astype(np.int64), axis=1) / float(1 << TABLE_BITS)
