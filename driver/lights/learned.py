"""learned: the light tree's choice steered by where light has actually arrived, learned
during the render from the shadow rays' outcomes (cl/lights/learned.cl samples with it).

What is learned. Shading points are binned into cells of a hashed grid over position and the
normal's dominant signed axis (the two faces of a wall fall in different cells), at
LEARNED_LEVELS resolutions, each cell's parent twice as coarse: a cell's estimates lean on
its parent's where it has few samples of its own (make_tables). The lights are split into
groups by a cut of the light tree (every node at depth `cut_depth`, and the leaves above
it). Every next-event sample of the learning window leaves a record
(manylights.lights.learner, which also holds a render's state): its (cell, group), whether
its light arrived, its estimate (luminance) and the ratio of the tree's own pmf of its light
to the pmf it was chosen with. From their sums the host estimates, for every node x of the
tree down to the cut, the square root of the second moment of what the lights below x bring
to the cell per unit of the tree's probability of choosing below x (make_tables), and
stores it per cell as a byte relative to the cell's largest: the factor k / 255 on that
node's importance, k at least LEARNED_FACTOR_MIN (only the finest cells have tables: the
coarser ones are priors). Weighing the tree by it sends its choices where the light comes
from: it corrects both the importance bounds (which overrate a cluster of lights near the
point) and visibility (a node whose samples were blocked brings nothing), and the second
moment (rather than the mean) gives more to the lights that only some of the cell's points
see, as a variance-optimal choice must. The ratio makes the estimate right whatever tables
chose the samples: the sum of ratios below x estimates how often the tree alone would have
chosen below x.

How it samples. Exactly as `tree`, with each node's importance down to the cut multiplied by
its cell's factor: the descent spends fewer choices on the walls' other side and on lights
that cannot reach the cell. The factors are positive, so every light the tree gives a
positive pmf keeps one (the estimator stays unbiased), and `pmf` retraces the very same
weights, so sample and pmf agree bit for bit and MIS works. An untrained cell is the tree.

Reproducibility. The table used for sample index s is made from the samples of indices below
the largest power of two <= s and from a priming pass: before sample 0, one sample of every
PRIME_STRIDE-th pixel at a sample index of its own (PRIME_SAMPLE), chosen by the tree, whose
samples are thrown away (for s = 0 the priming's alone). Updates at fixed indices 0, 1, 2,
4, 8, from sums taken in the records' own order (integer counts, and float64 sums of the
float32 values in record order). So an image depends only on (scene, options, seed, spp),
never on the pass size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manylights.constants import (LEARNED_CELLS as CELLS, LEARNED_FACTOR_MIN as FACTOR_MIN,
                                  LEARNED_FACTOR_ONE as FACTOR_ONE, LEARNED_GROUPS as MAX_GROUPS,
                                  LEARNED_LEVELS as LEVELS, LEARNED_NODES as MAX_NODES,
                                  LEARNED_ROWS as MAX_ROWS, LEARNED_UNTIL)
from manylights.lights.tree import last_light_tree

# Cells along the scene's longest side at the finest level (the coarsest has
# GRID_RESOLUTION >> (LEVELS - 1)). A cell pools its samples with its parents' (make_tables),
# so where a fine cell has few samples a group its parents rank them, and where it has many
# it ranks them itself (docs/visibility.md has the sweep of resolutions and cuts).
GRID_RESOLUTION = 32
# The prior of a node's factor: as if PRIOR_SAMPLES samples at the parent cell's estimate (at
# the coarsest level, the cell's mean) had been counted below it before any was, so that a
# few unlucky (or lucky) samples do not decide it.
PRIOR_SAMPLES = 16.0
# A new render's first tables come from a priming pass: one sample of every PRIME_STRIDE-th
# pixel, chosen by the tree, at the sample index PRIME_SAMPLE (no image sample has it), its
# samples thrown away. Without it sample 0 is the tree's, which after 8 samples is a third
# of the error where learning pays most (docs/visibility.md). 0: no priming.
PRIME_STRIDE = 8
PRIME_SAMPLE = 2**32 - 1
# What a record adds to its (cell, group)'s moments (record_moments): 1, its estimate X; 2,
# X^2 / r, r its ratio of the tree's pmf to the pmf it was chosen with, and the factors are
# then the square roots of the estimates (make_tables). docs/visibility.md has both measured.
MOMENT = 2
# sums_by_key's dense slots are used up to DENSE_SLOTS_MIN of them, or DENSE_SLOTS_PER_KEY
# per key where there are more keys: past that a sort is cheaper than the slots' memory.
DENSE_SLOTS_MIN = 1 << 16
DENSE_SLOTS_PER_KEY = 4


@dataclass
class LearnedLayout:
    """The groups (a cut of the light tree), the nodes the tables cover, the grid of cells."""
    cut_depth: int
    num_nodes: int            # the nodes of depth <= cut_depth: 0 .. num_nodes - 1
    group_node: np.ndarray    # (G,) int32: the tree node of each group
    light_group: np.ndarray   # (N,) int32: each light's group, -1 where not in the tree
    node_groups: np.ndarray   # (num_nodes, G) bool: the groups below (or at) each node
    cells: int
    # (8,) float32: the grid's origin (x, y, z), 1 / cell size, num_nodes, 0, 0, 0
    grid: np.ndarray
    # (num_nodes,) int64: a group node's group, else -1; and an interior node's first child
    # (the second is the next node), else -1. Children come after their parents.
    node_group: np.ndarray | None = None
    node_child: np.ndarray | None = None
    # The interior nodes down to the cut, by depth (a list of int64 arrays, the root's first).
    interior_by_depth: list | None = None

    @property
    def num_groups(self) -> int:
        return int(self.group_node.shape[0])


def node_depths(tree) -> np.ndarray:
    """(num_nodes,) int: edges from the root of a LightTree (siblings adjacent, as lights.tree
    lays them)."""
    is_leaf, child = tree.is_leaf, tree.child
    depth = np.zeros(tree.num_nodes, np.int64)
    level = np.array([0])
    d = 0
    while level.size:
        depth[level] = d
        interior = level[~is_leaf[level]]
        first = child[interior]
        level = np.concatenate([first, first + 1]) if first.size else first
        d += 1
    return depth


def choose_cut_depth(depths: np.ndarray, is_leaf: np.ndarray, max_groups: int,
                     max_nodes: int) -> int:
    """The deepest cut with at most max_groups groups whose nodes (every node down to it)
    are at most max_nodes and come first in the tree's order."""
    best = 0
    for d in range(0, int(depths.max()) + 1):
        groups = int(np.count_nonzero(depths == d) + np.count_nonzero(is_leaf & (depths < d)))
        nodes = np.flatnonzero(depths <= d)
        if groups > max_groups or nodes.size > max_nodes or nodes.max() != nodes.size - 1:
            break
        best = d
    return best


def build_layout(tree, bounds_min, bounds_max, max_groups: int = MAX_GROUPS,
                 max_nodes: int = MAX_NODES, cells: int = CELLS,
                 resolution: int | None = None) -> LearnedLayout:
    """The learned estimator's groups from a LightTree (lights.tree) and its grid over the
    box [bounds_min, bounds_max] of the scene, `resolution` cells along its longest side at
    the finest level (default GRID_RESOLUTION)."""
    if resolution is None:
        resolution = GRID_RESOLUTION
    if cells & (cells - 1) or cells < 8 ** (LEVELS - 1):
        raise ValueError(f"cells must be a power of two, at least 8^{LEVELS - 1} (got {cells})")
    depths = node_depths(tree)
    is_leaf, child = tree.is_leaf, tree.child
    cut = choose_cut_depth(depths, is_leaf, max_groups, max_nodes)
    num_nodes = int(np.count_nonzero(depths <= cut))
    in_cut = (depths == cut) | (is_leaf & (depths < cut))
    group_node = np.flatnonzero(in_cut).astype(np.int32)
    group_of_node = np.full(tree.num_nodes, -1, np.int64)
    group_of_node[group_node] = np.arange(len(group_node))
    # Each node's groups, bottom-up: a group is below itself, an interior node above the
    # cut has its two children's.
    node_groups = np.zeros((num_nodes, len(group_node)), bool)
    node_groups[group_node, np.arange(len(group_node))] = True
    for d in range(cut - 1, -1, -1):
        for x in np.flatnonzero((depths == d) & ~is_leaf):
            c = int(child[x])
            node_groups[x] = node_groups[c] | node_groups[c + 1]
    # Each light's group, walking its trail down to the cut.
    trails = tree.trails
    light_group = np.full(len(trails), -1, np.int32)
    idx = np.flatnonzero((trails >> np.uint64(63)) == 0)
    node = np.zeros(idx.size, np.int64)
    t = trails[idx]
    for d in range(cut):
        interior = ~is_leaf[node]
        bit = ((t >> np.uint64(d)) & np.uint64(1)).astype(np.int64)
        node = np.where(interior, child[node] + bit, node)
    g = group_of_node[node]
    assert np.all(g >= 0), "every light in the tree lies below one cut node"
    light_group[idx] = g
    lo = np.asarray(bounds_min, np.float64)
    hi = np.asarray(bounds_max, np.float64)
    extent = float(np.max(hi - lo)) if np.all(np.isfinite(hi - lo)) else 0.0
    cell = extent / resolution if extent > 0 else 1.0
    grid = np.array([lo[0], lo[1], lo[2], 1.0 / cell, num_nodes, 0, 0, 0], np.float32)
    node_child = np.where((depths[:num_nodes] < cut) & ~is_leaf[:num_nodes],
                          child[:num_nodes], -1)
    interior_by_depth = [np.flatnonzero((node_child >= 0) & (depths[:num_nodes] == d))
                         for d in range(cut)]
    return LearnedLayout(cut, num_nodes, group_node, light_group, node_groups, cells, grid,
                         group_of_node[:num_nodes], node_child, interior_by_depth)


def learning_boundaries(spp: int) -> list[int]:
    """The sample indices at which the tables are made anew: 1, 2, 4, ... below spp, up to
    LEARNED_UNTIL."""
    out, b = [], 1
    while b < spp and b <= LEARNED_UNTIL:
        out.append(b)
        b *= 2
    return out


def split_at_boundaries(sample0: int, count: int) -> list[tuple[int, int]]:
    """A pass of samples sample0 .. sample0 + count - 1 cut where a table changes, as
    (first, count) pieces: at 1, 2, 4, ... up to LEARNED_UNTIL."""
    out = []
    end = sample0 + count
    s = sample0
    while s < end:
        if s >= LEARNED_UNTIL:
            out.append((s, end - s))
            break
        nxt = 1 if s == 0 else 1 << s.bit_length()   # the next power of two above s
        e = min(end, nxt)
        out.append((s, e - s))
        s = e
    return out


def make_tables(keys: np.ndarray, moment_sums: np.ndarray, ratio_sums: np.ndarray,
                layout: LearnedLayout, device=None) -> tuple[np.ndarray, np.ndarray]:
    """The factors of the cells that have records, from their per-(cell, group) sums (sorted
    `keys` cell * MAX_GROUPS + group, beside each the sum of the records' moments,
    record_moments, and that of their ratios r of the tree's pmf to the pmf they were chosen
    with): (cells,) int64 and (cells, MAX_NODES) uint8 rows; every other cell keeps
    FACTOR_ONE (cell_factors). For each node x down to the cut, over the groups below it, at
    the coarsest level:

        a_x = (sum of moments + PRIOR m) / (sum of r + PRIOR),

    m the cell's own (sum of moments) / (sum of r), and at each finer level the same with the
    parent cell's a_x in place of m (a cell's parent is cell >> 3, its sums those of its
    children: cl/lights/learned.cl's hash). With MOMENT 2 a record's moment is X^2 / r, X
    its estimate, and the sum of them below x estimates the sum over the lights below x of
    their second moment over the tree's pmf (S_x), the sum of r how often the tree alone
    would have chosen below x (P_x); the factor is f_x = sqrt(a_x) ~ sqrt(S_x / P_x), the
    variance-optimal correction of the tree's pmf that one factor per (cell, node) can make
    over a cell whose points see the lights differently (with MOMENT 1, X itself: the
    factor a_x ~ C_x / P_x, what the lights below x bring per unit of the tree's
    probability, optimal where every point of the cell sees the same). Either way a node
    whose samples were blocked gets a small factor. The PRIOR pseudo-samples keep a node of
    few samples near its parent cell's estimate. Stored for the finest cells relative to
    the cell's largest, the byte nearest 255 f_x / max f (factor_thresholds), at least
    FACTOR_MIN; a cell whose moments are all 0 keeps FACTOR_ONE (the tree's own weights).
    At most MAX_ROWS cells get rows: those the tree would have sampled most (largest P at
    the root; the others keep FACTOR_ONE). `device`: a learned_tables.DeviceTables, which makes each level's
    estimates on an OpenCL device with the same arithmetic (the same tables)."""
    levels = table_levels(keys, moment_sums, ratio_sums, layout)
    if device is not None:
        return device.tables(levels, layout)
    above = None                  # (cells, a (nodes, cells)) of the level above
    for level in range(LEVELS - 1, 0, -1):
        above = _level_estimates(*levels[level], layout, above)
    return _level_estimates(*levels[0], layout, above, rows=True)


def table_levels(keys: np.ndarray, moment_sums: np.ndarray, ratio_sums: np.ndarray,
                 layout: LearnedLayout) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """make_tables' sums at each level, finest first: (sorted keys, sums of the moments,
    sums of the ratios), the keys in the layout's groups; the finest level's cells at most
    MAX_ROWS, those the tree would have sampled most (largest sum of ratios)."""
    g = layout.num_groups
    keys = np.asarray(keys, np.int64)
    in_layout = (keys % MAX_GROUPS) < g
    keys = keys[in_layout]
    moment_sums = np.asarray(moment_sums, np.float64)[in_layout]
    ratio_sums = np.asarray(ratio_sums, np.float64)[in_layout]
    # A parent's sums are its children's, added in the order of their keys (np.bincount
    # adds in input order).
    levels = [(keys, moment_sums, ratio_sums)]
    for _ in range(LEVELS - 1):
        k, v, r = levels[-1]
        parent = (k // MAX_GROUPS >> 3) * MAX_GROUPS + k % MAX_GROUPS
        u, _, (pv, pr) = sums_by_key(parent, v, r)
        levels.append((u, pv, pr))
    cells, first, col = _cell_runs(levels[0][0] // MAX_GROUPS)
    if cells.size > MAX_ROWS:
        p_root = np.add.reduceat(levels[0][2], first)
        pick = np.zeros(cells.size, bool)
        pick[np.argsort(-p_root, kind="stable")[:MAX_ROWS]] = True
        levels[0] = tuple(a[pick[col]] for a in levels[0])
    return levels


def record_moments(estimates: np.ndarray, ratios: np.ndarray) -> np.ndarray:
    """(n,) float64: what each record adds to its (cell, group)'s moments, from its estimate
    X and ratio r (float64): X (MOMENT 1) or X^2 / r (MOMENT 2; 0 where r is 0, which a
    chosen light's tree pmf, positive, does not give but a float32 ratio may underflow to)."""
    if MOMENT == 1:
        return estimates
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ratios > 0, estimates * estimates / ratios, 0.0)


def sums_by_key(keys: np.ndarray, *weights: np.ndarray):
    """The distinct keys (cell * MAX_GROUPS + group, cell < CELLS) in increasing order, how
    often each occurs, and for each of `weights` its sum per key, added in the input's order
    (np.bincount's), so the sums depend on that order only. Where the cells that occur times
    the groups that do are few (most windows), one slot per (cell, group) of those and no
    sort; else np.unique's sort. Both make the same additions in the same order."""
    keys = np.asarray(keys, np.int64)
    if keys.size == 0:
        return keys.copy(), np.zeros(0, np.int64), [np.zeros(0) for _ in weights]
    cell, group = keys // MAX_GROUPS, keys % MAX_GROUPS
    present = np.zeros(CELLS, bool)
    present[cell] = True
    cells = np.flatnonzero(present)
    span = int(group.max()) + 1
    slots = cells.size * span
    if slots <= max(DENSE_SLOTS_PER_KEY * keys.size, DENSE_SLOTS_MIN):
        index = np.zeros(CELLS, np.int64)
        index[cells] = np.arange(cells.size)
        slot = index[cell] * span + group
        counts = np.bincount(slot, minlength=slots)
        used = np.flatnonzero(counts)
        return (cells[used // span] * MAX_GROUPS + used % span, counts[used],
                [np.bincount(slot, weights=w, minlength=slots)[used] for w in weights])
    out, inv = np.unique(keys, return_inverse=True)
    inv = inv.ravel()
    return (out, np.bincount(inv, minlength=out.size),
            [np.bincount(inv, weights=w, minlength=out.size) for w in weights])


def _cell_runs(cell_of: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cells of sorted keys' cell numbers, each cell's first key and each key's cell's
    index (the keys are sorted, so a cell's keys are one run: no sort needed)."""
    starts = np.ones(cell_of.size, bool)
    starts[1:] = cell_of[1:] != cell_of[:-1]
    first = np.flatnonzero(starts)
    return cell_of[first], first, np.cumsum(starts) - 1


def _level_estimates(keys, moment_sums, ratio_sums, layout, above, rows=False):
    """One level's cells (those with samples) and their a_x ((nodes, cells) float64): with
    PRIOR pseudo-samples at the cell's mean (above None: the coarsest level) or at the
    parent's a_x (above: the parent level's (cells, a)). `rows`: the finest level, whose
    cells' a_x become make_tables' rows (the cells with some a_x > 0, and their rows). `keys`
    sorted, so a chunk of cells is a slice of them."""
    g = layout.num_groups
    cell_of, group_of = keys // MAX_GROUPS, keys % MAX_GROUPS
    cells, _, col = _cell_runs(cell_of)
    if above is not None:
        parent_col = np.searchsorted(above[0], cells >> 3)
    if rows:
        out = np.full((cells.size, MAX_NODES), FACTOR_ONE, np.uint8)
        lit = np.zeros(cells.size, bool)
        thresholds = factor_thresholds()
    else:
        out = np.empty((layout.num_nodes, cells.size))
    # Cells in chunks, so that the dense (groups, 2, chunk) and (nodes, 2, chunk) arrays stay
    # in cache (fresh pages of large temporaries cost more than the arithmetic): about 256 KB.
    chunk = max(16, (1 << 15) // layout.num_nodes)
    for c0 in range(0, cells.size, chunk):
        c1 = min(cells.size, c0 + chunk)
        k0, k1 = np.searchsorted(col, [c0, c1])
        both = np.zeros((g, 2, c1 - c0))
        both[group_of[k0:k1], 0, col[k0:k1] - c0] = moment_sums[k0:k1]
        both[group_of[k0:k1], 1, col[k0:k1] - c0] = ratio_sums[k0:k1]
        sums = node_sums(both, layout)
        c, p = sums[:, 0], sums[:, 1]
        if above is None:
            with np.errstate(invalid="ignore", divide="ignore"):
                prior = np.where(p[0] > 0, c[0] / p[0], 0.0)[None, :]
        else:
            prior = above[1][:, parent_col[c0:c1]]
        a = (c + PRIOR_SAMPLES * prior) / (p + PRIOR_SAMPLES)
        if not rows:
            out[:, c0:c1] = a
            continue
        top = a.max(axis=0)
        on = top > 0
        q = np.searchsorted(thresholds, a[:, on] / top[on], side="right")
        idx = np.flatnonzero(on) + c0
        out[idx, :layout.num_nodes] = np.maximum(q, FACTOR_MIN).T.astype(np.uint8)
        lit[idx] = True
    if rows:
        return cells[lit].astype(np.int64), out[lit]
    return cells, out


def factor_thresholds() -> np.ndarray:
    """(FACTOR_ONE,) float64: the byte of a node whose estimate is a share t of its cell's
    largest is the number of these at most t (before the floor FACTOR_MIN): ((k - 1/2) /
    FACTOR_ONE)^MOMENT for k = 1 .. FACTOR_ONE, so that the byte k is the nearest to
    FACTOR_ONE t^(1/MOMENT), the square root taken exactly (by comparing squares) where a
    device's sqrt need not be correctly rounded."""
    x = (np.arange(1, FACTOR_ONE + 1) - 0.5) / FACTOR_ONE
    return x * x if MOMENT == 2 else x


def cell_factors(cells: np.ndarray, rows: np.ndarray, cell: int) -> np.ndarray:
    """(MAX_NODES,) uint8: one cell's factors in the table of make_tables' (cells, rows):
    its row, or FACTOR_ONE (the tree's own weights) for a cell without one."""
    i = np.flatnonzero(np.asarray(cells) == cell)
    return rows[i[0]] if i.size else np.full(MAX_NODES, FACTOR_ONE, np.uint8)


def table_buffers(cells: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The device's table: (CELLS,) int32 each cell's row, and the rows (1 + len(cells),
    MAX_NODES) uint8, row 0 every factor 1 (the tree's own weights) for the cells without
    one of their own."""
    row_of = np.zeros(CELLS, np.int32)
    row_of[np.asarray(cells, np.int64)] = np.arange(1, len(cells) + 1, dtype=np.int32)
    table = np.empty((len(cells) + 1, MAX_NODES), np.uint8)
    table[0] = FACTOR_ONE
    table[1:] = rows
    return row_of, table


def node_sums(group_sums: np.ndarray, layout: LearnedLayout) -> np.ndarray:
    """(nodes, ...) sums over each node's groups of per-group sums ((G, ...): any trailing
    shape), bottom-up, a parent the sum of its two children: elementwise float64 additions
    in a fixed order (a matrix product's order depends on the BLAS), so the same tables on
    every machine."""
    out = np.empty((layout.num_nodes,) + group_sums.shape[1:])
    groups = np.flatnonzero(layout.node_group >= 0)
    out[groups] = group_sums[layout.node_group[groups]]
    # The interior nodes a depth at a time, deepest first: every child is done before its
    # parent, and each parent is one addition of its two children.
    for interior in layout.interior_by_depth[::-1]:
        a = layout.node_child[interior]
        out[interior] = out[a] + out[a + 1]
    return out


def scene_bounds(scene):
    """The box of the scene's triangles and lights (float64 corners)."""
    pts = [np.asarray(scene.triangles, np.float64).reshape(-1, 3)]
    lights = scene.lights
    if len(lights):
        pts += [lights.p, lights.p + lights.e1, lights.p + lights.e2,
                lights.p + lights.e1 + lights.e2]
    pts = [p for p in pts if p.size]
    if not pts:
        return np.zeros(3), np.ones(3)
    pts = np.concatenate(pts)
    return pts.min(axis=0), pts.max(axis=0)


def layout_of(scene) -> LearnedLayout:
    """The layout of a scene's learned estimator, from its light tree (the one built last
    for these lights, lights.tree.last_light_tree)."""
    return build_layout(last_light_tree(scene.lights), *scene_bounds(scene))


def layout_buffers(lay: LearnedLayout) -> dict[str, np.ndarray]:
    """The learned structure's buffers (lights.structures.LEARNED): the groups and the grid,
    an untrained table (every cell on row 0, the tree's own weights) and one-element
    placeholders for the records; each render has its own table and records
    (lights.learner.Learner)."""
    group = lay.light_group if len(lay.light_group) else np.full(1, -1, np.int32)
    row_of, table = table_buffers(np.zeros(0, np.int64), np.zeros((0, MAX_NODES), np.uint8))
    return {"learned_light_group": group, "learned_grid": lay.grid,
            "learned_rows": row_of, "learned_table": table,
            "learned_records": np.zeros(1, np.uint32),
            "learned_values": np.zeros(2, np.float32)}
