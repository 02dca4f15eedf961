"""The learned estimator's tables made on the OpenCL device (cl/lights/learned_tables.cl), a
work-item per cell: the same float64 operations as make_tables' numpy levels, in the same
order, so the same tables bit for bit, at a fraction of the host's time (the numpy version
works on every (cell, node) of a level as arrays, a few passes over them each with its own
temporaries). Devices without doubles use the numpy version (`for_context` gives None)."""

from __future__ import annotations

import numpy as np

from manylights.constants import LEARNED_GROUPS as MAX_GROUPS, LEARNED_NODES as MAX_NODES
from manylights.lights import learned
from manylights.lights.learned import LearnedLayout, _cell_runs
from manylights.renderer.program import ProgramSpec, build

PROGRAM = ProgramSpec(("lights/learned_tables.cl",), (), ())
# The scratch of per-node sums a launch uses at most (a launch covers as many cells as fit).
SCRATCH_BYTES = 16 << 20
# Work-items per work-group, fixed: PoCL compiles a kernel anew for each work-group size it
# meets, and the runtime's own choice would follow each level's number of cells.
LOCAL_SIZE = 16


class DeviceTables:
    """make_tables' level estimates on one context's device (learned.make_tables(...,
    device=...))."""

    def __init__(self, ctx, queue):
        import pyopencl as cl
        self.ctx, self.queue = ctx, queue
        self.kernel = cl.Kernel(build(ctx, PROGRAM), "learned_level")
        self._layout = None
        self._thresholds = self._buffer(learned.factor_thresholds())
        # One launch of no cells: the work-group's compilation happens here, at start-up,
        # not in the render's first table update.
        one = self._buffer(np.zeros(1, np.float64))
        self._launch(0, 0, 1, one, one, one, one, one, one, one, 0, None, None, one, one,
                     None, None)
        queue.finish()

    @classmethod
    def for_context(cls, ctx, queue) -> "DeviceTables | None":
        """A DeviceTables where the device has doubles, else None."""
        if "cl_khr_fp64" not in ctx.devices[0].extensions:
            return None
        return cls(ctx, queue)

    def _buffer(self, a: np.ndarray):
        import pyopencl as cl
        a = np.ascontiguousarray(a)
        if a.size == 0:
            a = np.zeros(1, a.dtype)
        return cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                         hostbuf=a)

    def _layout_buffers(self, layout: LearnedLayout):
        if self._layout is None or self._layout[0] is not layout:
            interior = np.concatenate([np.zeros(0, np.int64)]
                                      + list(layout.interior_by_depth[::-1]))
            self._layout = (layout, self._buffer(layout.group_node.astype(np.int32)),
                            self._buffer(layout.node_child.astype(np.int32)),
                            self._buffer(interior.astype(np.int32)), interior.size)
        return self._layout[1:]

    def _launch(self, cell0, cells, nodes, key_first, key_group, key_moment, key_ratio,
                group_node, node_child, interior, num_interior, parent_row, above, sums,
                est, table, lit):
        size = max(1, -(-cells // LOCAL_SIZE)) * LOCAL_SIZE
        self.kernel(self.queue, (size,), (LOCAL_SIZE,), np.uint32(cell0), np.uint32(cells),
                    np.uint32(nodes), key_first, key_group, key_moment, key_ratio, group_node,
                    node_child, interior, np.uint32(num_interior), parent_row, above,
                    np.float64(learned.PRIOR_SAMPLES), self._thresholds, sums, est, table,
                    lit)

    def tables(self, levels: list, layout: LearnedLayout) -> tuple[np.ndarray, np.ndarray]:
        """make_tables' (cells, rows) from its table_levels (finest first)."""
        import pyopencl as cl
        mf = cl.mem_flags
        nodes = layout.num_nodes
        group_node, node_child, interior, num_interior = self._layout_buffers(layout)
        chunk = max(1, SCRATCH_BYTES // (16 * nodes))
        above = None                     # (cells, est buffer) of the level above
        for level in range(len(levels) - 1, -1, -1):
            keys, moments, ratios = levels[level]
            cells, first, _ = _cell_runs(keys // MAX_GROUPS)
            n = cells.size
            finest = level == 0
            if n == 0:
                return np.zeros(0, np.int64), np.zeros((0, MAX_NODES), np.uint8)
            key_first = np.append(first, keys.size).astype(np.uint32)
            parent_row = (None if above is None else
                          self._buffer(np.searchsorted(above[0], cells >> 3).astype(np.int32)))
            bufs = [self._buffer(key_first), self._buffer((keys % MAX_GROUPS).astype(np.uint8)),
                    self._buffer(moments.astype(np.float64)),
                    self._buffer(ratios.astype(np.float64))]
            sums = cl.Buffer(self.ctx, mf.READ_WRITE, 16 * nodes * min(chunk, n))
            if finest:
                est = None
                table = cl.Buffer(self.ctx, mf.WRITE_ONLY, n * MAX_NODES)
                lit = cl.Buffer(self.ctx, mf.WRITE_ONLY, n)
            else:
                est = cl.Buffer(self.ctx, mf.READ_WRITE, 8 * nodes * n)
                table = lit = None
            for c0 in range(0, n, chunk):
                self._launch(c0, min(chunk, n - c0), nodes, *bufs, group_node, node_child,
                             interior, num_interior, parent_row,
                             None if above is None else above[1], sums, est, table, lit)
            above = (cells, est)
        rows = np.empty((n, MAX_NODES), np.uint8)
        on = np.empty(n, np.uint8)
        cl.enqueue_copy(self.queue, rows, table)
        cl.enqueue_copy(self.queue, on, lit)
        on = on.astype(bool)
        return cells[on].astype(np.int64), rows[on]
