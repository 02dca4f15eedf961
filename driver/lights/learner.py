"""One render's learned state (Learner) and how the outcomes of its learning window's
next-event samples are added up: without atomics, in an order that depends only on the
samples.

While a render learns, the kernel does not add to shared counts. Each work-item writes one
record per next-event sample whose light is in the tree, in turn, to its own share of a
launch's record buffers (cl/lights/learned.cl): the sample's (cell, group) and whether its
light arrived, as ((cell * LEARNED_GROUPS + group) << 1) | arrived, and beside it two floats,
the sample's estimate and the ratio of the tree's pmf of its light to the pmf it was chosen
with. Its counter `learned_outcomes` (scene_params.COUNTERS) says how many it had. The host
adds them up per (cell, group) where records fell, and only there (GroupSums: sorted keys,
so the state grows with the cells a render sees, not with cells x groups): the trials and
hits (integer sums, the same in any order) and, in float64, the values the tables are made
from (learned.make_tables), in one canonical order: a window's records are kept until the
window ends and then added by work-item, so the sums, the tables and the images do not
depend on how passes and launches were split.

A work-item's share holds `count` (the launch's samples per item) times the most outcomes
one camera sample can have (outcomes_per_sample): a next-event estimate of SHADOW_RAYS
shadow rays at each vertex that has one, one vertex for `direct`, max_depth - 1 for `path`.
An unbounded path has no most; its share is sized for UNBOUNDED_PATH_VERTICES vertices, and
a work-item whose samples had more records than its share holds (its counter says how many)
is rendered again, alone with the other such items, with room for all of them: the same
(pixel, sample) gives the same records, and the second rendering's samples are thrown away.
The record buffer is at most RECORD_BUDGET_BYTES: a launch covers as many items as fit (a
pass is launched in several when they do not), and it is freed once the render stops
learning.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from manylights.constants import (LEARNED_CELLS as CELLS,
                                  LEARNED_GROUPS as MAX_GROUPS, LEARNED_NODES as MAX_NODES,
                                  LEARNED_UNTIL)
from manylights.lights.learned import (LearnedLayout, make_tables, record_moments, sums_by_key,
                                       table_buffers)

# A launch's records at most: bounds the learning window's device memory. A record is a
# uint code and two floats.
RECORD_BUDGET_BYTES = 16 << 20
RECORD_BYTES = 12
# Vertices past rr_depth that an unbounded path's share of records allows for. Russian
# roulette keeps a path at a vertex with about its throughput's probability (at most 0.95),
# so longer paths are rare unless the albedos are near 1; a work-item whose samples had more
# records than its share (pooled over its samples) is rendered again (the module's docstring).
UNBOUNDED_PATH_EXTRA = 11
# The record's code: (cell, group) above one bit of "arrived".
assert 2 * CELLS * MAX_GROUPS <= 2**32


def outcomes_per_sample(integrator: str, max_depth: int, rr_depth: int,
                        shadow_rays: int) -> int:
    """The most next-event outcomes one camera sample has (the integrators call the
    estimator SHADOW_RAYS times a vertex, cl/integrators/nee.cl next_event): `direct` at its
    first hit; `path` at every vertex before its last segment (path.cl stops before next-
    event estimation at depth max_depth), so max_depth - 1 vertices; an unbounded path has no
    most, and gets rr_depth + UNBOUNDED_PATH_EXTRA (the longer ones are counted again)."""
    if integrator == "direct":
        vertices = 1
    elif max_depth >= 0:
        vertices = max(max_depth - 1, 0)
    else:
        vertices = rr_depth + UNBOUNDED_PATH_EXTRA
    return vertices * shadow_rays


@dataclass
class GroupSums:
    """Per-(cell, group) sums of records, only for the (cell, group)s that have any: `keys`
    (sorted, cell * MAX_GROUPS + group) and beside each its trials, hits (int64), and in
    float64 the summed moments (learned.record_moments: each record's estimate X, or X^2 / r
    with learned.MOMENT 2) and the summed ratios r."""
    keys: np.ndarray
    trials: np.ndarray
    hits: np.ndarray
    moments: np.ndarray
    ratios: np.ndarray

    FIELDS = ("keys", "trials", "hits", "moments", "ratios")

    @classmethod
    def empty(cls) -> "GroupSums":
        z = np.zeros(0, np.int64)
        return cls(z, z.copy(), z.copy(), np.zeros(0), np.zeros(0))

    @classmethod
    def of_records(cls, rows: np.ndarray, codes: np.ndarray, values: np.ndarray) -> "GroupSums":
        """The sums of records (codes, and values (n, 2): estimate, ratio), added in one
        canonical order whatever launches brought them: by work-item (`rows`, stably, so a
        work-item's records stay in sample order). Float sums depend on their order; this
        one depends only on the samples, so the tables do not depend on the pass size."""
        order = np.argsort(rows, kind="stable")
        code = np.asarray(codes, np.int64)[order]
        v = np.asarray(values, np.float32).reshape(-1, 2)[order].astype(np.float64)
        keys, trials, (hits, moment, ratio) = sums_by_key(
            code >> 1, code & 1, record_moments(v[:, 0], v[:, 1]), v[:, 1])
        return cls(keys, trials.astype(np.int64), hits.astype(np.int64), moment, ratio)

    def __add__(self, later: "GroupSums") -> "GroupSums":
        """These sums and a later window's: each key's own sum plus the later one (the
        float64 additions a dense running sum would make, in the same order)."""
        # Both key lists are sorted: a stable sort of the two runs is one merge.
        both = np.concatenate([self.keys, later.keys])
        order = np.argsort(both, kind="stable")
        merged = both[order]
        first = np.ones(merged.size, bool)
        first[1:] = merged[1:] != merged[:-1]
        at = np.empty(both.size, np.int64)
        at[order] = np.cumsum(first) - 1
        keys = merged[first]
        mine, theirs = at[:self.keys.size], at[self.keys.size:]
        out = []
        for a, b in zip(self.arrays()[1:], later.arrays()[1:]):
            s = np.zeros(keys.size, a.dtype)
            s[mine] = a
            s[theirs] += b
            out.append(s)
        return GroupSums(keys, *out)

    def arrays(self) -> tuple:
        return tuple(getattr(self, f) for f in self.FIELDS)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self.arrays())


@dataclass
class Update:
    at: int                 # the sample index from which the tables are used
    trained_cells: int      # cells with at least one counted sample
    seconds: float          # host time: making and uploading the tables


@dataclass
class Learner:
    """One render's learned state (a plain render's, or one region's of a selective
    render): the tables in use on the device, the counts on the host. `prepare(s)` before a
    launch whose samples start at s makes the tables anew at each power of two, from the
    samples before it (those the render has merged: passes come in sample order).
    `per_sample`: outcomes_per_sample of the render's options."""
    ctx: object
    queue: object
    layout: LearnedLayout
    per_sample: int
    made_at: int = 0
    updates: list = field(default_factory=list)
    count_seconds: float = 0.0      # host time: reading the records back and counting them
    records_peak_bytes: int = 0
    table_peak_bytes: int = 0
    rendered_again: int = 0         # work-items rendered again for records that did not fit
    primed_pixels: int = 0          # pixels of the priming pass (one sample each, not kept)
    # Makes the tables on the device (lights.learned_tables), where it has doubles; None:
    # on the host (the same tables).
    device_tables: object = None

    def __post_init__(self):
        self.table = self.rows = None
        # The cells of the table in use that have rows of their own, and the rows
        # (make_tables); every other cell has the tree's own weights.
        self._set_table(np.zeros(0, np.int64), np.zeros((0, MAX_NODES), np.uint8))
        # Per (cell, group) where records fell: trials, hits, and in float64 the records'
        # moments and their ratios of the tree's pmf to the pmf they were chosen with.
        self.sums = GroupSums.empty()
        # The records of the tables' current window not yet summed: (work-item, code,
        # values), summed in GroupSums.of_records' order when the window ends.
        self.pending = []
        self._records = None        # the record buffers, kept between launches while learning

    @property
    def nbytes(self) -> int:
        """Device bytes at the peak: the table and the largest record buffer."""
        return self.table_peak_bytes + self.records_peak_bytes

    @property
    def host_bytes(self) -> int:
        """Host bytes of the state: the sums, the table's own rows and the pending records."""
        return (self.sums.nbytes + self.table_rows.nbytes + self.table_cells.nbytes
                + sum(a.nbytes for batch in self.pending for a in batch))

    def learning(self, sample0: int) -> bool:
        """Do samples from sample0 on still count (LEARNED_UNTIL)?"""
        return sample0 < LEARNED_UNTIL

    def recording(self, learning: bool, count: int, items: int,
                  capacity: int | None = None) -> "Recording":
        """The learned buffers of the launches of `items` work-items of `count` samples
        each, counting their outcomes if `learning`. `capacity`: records a work-item, if not
        count * per_sample."""
        if not learning or self.per_sample == 0:
            self._records = None        # the render has stopped learning: freed
            return Recording(self, 0, max(items, 1), None)
        cap = count * self.per_sample if capacity is None else capacity
        per_launch = max(1, min(items, (RECORD_BUDGET_BYTES // RECORD_BYTES) // cap))
        return Recording(self, cap, per_launch, *self._record_buffers(cap * per_launch))

    def _record_buffers(self, records: int):
        """The code buffer (4 bytes a record) and the values buffer (8 bytes a record)."""
        import pyopencl as cl
        if self._records is None or self._records[0].size < 4 * records:
            self._records = None
            mf = cl.mem_flags
            self._records = (cl.Buffer(self.ctx, mf.WRITE_ONLY, 4 * records),
                             cl.Buffer(self.ctx, mf.WRITE_ONLY, 8 * records))
            self.records_peak_bytes = max(self.records_peak_bytes, RECORD_BYTES * records)
        return self._records

    def totals(self) -> GroupSums:
        """The sums so far, the current window's pending records included."""
        return self.sums + GroupSums.of_records(*self._pending_arrays())

    def prepare(self, sample0: int) -> None:
        at = 1 << (min(sample0, LEARNED_UNTIL).bit_length() - 1) if sample0 > 0 else 0
        if at <= self.made_at:
            return
        self._update(at)
        self.made_at = at

    def prime(self, pixels: int) -> None:
        """The tables for samples from 0 on, from a priming pass's records (one sample of
        `pixels` pixels), the only ones pending (passes.Renderer._prime)."""
        self.primed_pixels = pixels
        self._update(0)

    def _update(self, at: int) -> None:
        """Sum the pending records and make the tables used from sample `at` on."""
        t0 = time.perf_counter()
        self._sum_pending()
        self._set_table(*make_tables(self.sums.keys, self.sums.moments, self.sums.ratios,
                                     self.layout, self.device_tables))
        self.updates.append(Update(at, int(np.unique(self.sums.keys // MAX_GROUPS).size),
                                   time.perf_counter() - t0))

    def _set_table(self, cells: np.ndarray, rows: np.ndarray) -> None:
        import pyopencl as cl
        self.table_cells, self.table_rows = cells, rows
        row_of, table = table_buffers(cells, rows)
        mf = cl.mem_flags
        if self.rows is None:
            self.rows = cl.Buffer(self.ctx, mf.READ_ONLY, row_of.nbytes)
        cl.enqueue_copy(self.queue, self.rows, row_of)
        if self.table is None or self.table.size < table.nbytes:
            self.table = cl.Buffer(self.ctx, mf.READ_ONLY, table.nbytes)
        cl.enqueue_copy(self.queue, self.table, table)
        self.queue.finish()
        self.table_peak_bytes = max(self.table_peak_bytes, self.table.size + self.rows.size)

    def _pending_arrays(self):
        if not self.pending:
            return np.zeros(0, np.int64), np.zeros(0, np.uint32), np.zeros((0, 2), np.float32)
        return tuple(np.concatenate(a) for a in zip(*self.pending))

    def _sum_pending(self) -> None:
        if self.pending:
            self.sums = self.sums + GroupSums.of_records(*self._pending_arrays())
            self.pending = []

    STATE_KEYS = (("table_cells", np.int64), ("table_rows", np.uint8),
                  *((f"sum_{f}", np.float64 if f in ("moments", "ratios") else np.int64)
                    for f in GroupSums.FIELDS),
                  ("pending_items", np.int64), ("pending_codes", np.uint32),
                  ("pending_values", np.float32))

    def state(self) -> dict[str, np.ndarray]:
        """The table in use (its own rows), the sums so far, the window's pending records
        and the index the tables were made at: what a resumed render needs to go on
        learning as the uninterrupted one did."""
        out = {"table_cells": self.table_cells.copy(), "table_rows": self.table_rows.copy(),
               **{f"sum_{f}": a.copy() for f, a in zip(GroupSums.FIELDS, self.sums.arrays())},
               **dict(zip(("pending_items", "pending_codes", "pending_values"),
                          self._pending_arrays())),
               "made_at": np.int64(self.made_at)}
        return out

    def restore(self, state: dict) -> None:
        """Go on from a state() of the same render."""
        for k, _ in self.STATE_KEYS + (("made_at", np.int64),):
            if k not in state:
                raise ValueError(f"learned state: no {k}")
        st = {k: np.asarray(state[k], t) for k, t in self.STATE_KEYS}
        rows, cells = st["table_rows"].reshape(-1, MAX_NODES), st["table_cells"].ravel()
        if rows.shape[0] != cells.size or (cells.size and (cells.min() < 0
                                                           or cells.max() >= CELLS)):
            raise ValueError(f"learned state: table rows {rows.shape} for {cells.size} cells "
                             f"(of {CELLS})")
        sums = [st[f"sum_{f}"].ravel() for f in GroupSums.FIELDS]
        if len({a.size for a in sums}) != 1:
            raise ValueError("learned state: sums of different lengths")
        if sums[0].size and (np.any(np.diff(sums[0]) <= 0) or sums[0][0] < 0
                             or sums[0][-1] >= CELLS * MAX_GROUPS):
            raise ValueError("learned state: sum keys not sorted cells x groups")
        self._set_table(cells, rows)
        self.sums = GroupSums(*sums)
        self.pending = [(st["pending_items"].ravel(), st["pending_codes"].ravel(),
                         st["pending_values"].reshape(-1, 2))]
        self.made_at = int(state["made_at"])

    def record(self) -> dict:
        """For the run record: the updates, the memory and the host time they took."""
        return {"learned_updates": [u.at for u in self.updates],
                "learned_trained_cells": self.updates[-1].trained_cells if self.updates else 0,
                "learned_update_seconds": sum(u.seconds for u in self.updates),
                "learned_count_seconds": self.count_seconds,
                "learned_rendered_again": self.rendered_again,
                "learned_primed_pixels": self.primed_pixels,
                "learned_bytes": self.nbytes,
                "learned_host_bytes": self.host_bytes,
                "learned_cells": CELLS, "learned_groups": self.layout.num_groups,
                "learned_nodes": self.layout.num_nodes}


@dataclass
class Recording:
    """The learned buffers of the launches of one pass piece (args) and, while the render
    learns, the counting of their records after each launch (collect): `capacity` records a
    work-item, `per_launch` work-items a launch; capacity 0: nothing is recorded."""
    learner: Learner
    capacity: int
    per_launch: int
    buffer: object
    values: object = None
    # The pass's work-item of each launched item, where a launch covers a subset of them
    # (rendered again); None: the identity.
    item_rows: np.ndarray | None = None
    # Keep the records for the window's ordered sum (a plain pass), or add them up at once
    # (a pass of per-item sample ranges, whose samples no table is made from in order).
    defer: bool = True
    overflow: list = field(default_factory=list)    # (item indices, records each needed)
    counted: int = 0                                # records counted

    @property
    def args(self) -> dict:
        return {"learned_table": self.learner.table, "learned_rows": self.learner.rows,
                "learned_records": self.buffer,
                "learned_values": self.values, "learned_capacity": self.capacity}

    def collect(self, item0: int, items: int, event, counters_buf, counter: int,
                counters_per_item: int) -> None:
        """Count the records of the launch (`event`) of items item0 .. item0 + items - 1,
        whose numbers are column `counter` of counters_buf ((pass items,
        counters_per_item) uint32); remember the items that had more than their share."""
        import pyopencl as cl
        if not self.capacity:
            return
        event.wait()
        t0 = time.perf_counter()
        queue = self.learner.queue
        counters = np.empty((items, counters_per_item), np.uint32)
        cl.enqueue_copy(queue, counters, counters_buf, src_offset=4 * counters_per_item * item0)
        records = np.empty((items, self.capacity), np.uint32)
        cl.enqueue_copy(queue, records, self.buffer)
        values = np.empty((items, self.capacity, 2), np.float32)
        cl.enqueue_copy(queue, values, self.values)
        used = counters[:, counter].astype(np.int64)
        over = used > self.capacity
        if over.any():
            self.overflow.append((item0 + np.flatnonzero(over), used[over]))
            self.learner.rendered_again += int(np.count_nonzero(over))
            used[over] = 0              # counted when they are rendered again
        valid = np.flatnonzero((np.arange(self.capacity) < used[:, None]).ravel())
        rows = item0 + np.arange(items)
        if self.item_rows is not None:
            rows = self.item_rows[rows]
        # A record's two floats gathered as one 8-byte word (numpy gathers pairs slowly).
        pairs = values.view(np.uint64).ravel()[valid].view(np.float32).reshape(-1, 2)
        batch = (np.repeat(rows.astype(np.int64), used), records.ravel()[valid], pairs)
        if self.defer:
            self.learner.pending.append(batch)
        else:
            self.learner.sums = self.learner.sums + GroupSums.of_records(*batch)
        self.counted += int(used.sum())
        self.learner.count_seconds += time.perf_counter() - t0

    def overflowed(self) -> tuple[np.ndarray, np.ndarray]:
        """The items (indices in the pass) to render again, and the records each needed."""
        if not self.overflow:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return (np.concatenate([i for i, _ in self.overflow]),
                np.concatenate([u for _, u in self.overflow]))
