"""A renderer's error-against-time sweep and its per-call cost, from measured points.
Pure Python (tested in tests/benchmarks/test_peers.py).

A point is one render call: its spp, its wall seconds, the render-phase seconds of the
renderer's own timer where it has one (ours: kernel seconds, plus the learning's host time
for `learned`; Mitsuba: Dr.Jit's kernel execution times; LuxCore: its render-engine time;
Cycles: none) and its relMSE against the shared reference.

A call's fixed cost is what it takes whatever its spp: tracing, code generation, scene
sync, session start. It is measured the same way for every renderer: the 1-spp call's
time less one sample's, a sample's time being the slope of wall time between the 1-spp
call and the largest call, t(spp) = fixed + spp * per_spp through those two points; a
call's render phase is then its wall time less the fixed cost. Where the renderer times
its render phase itself, that timer's figures are kept beside (its fixed cost: the median
of wall less timer over the calls): ours is used as it is (our kernels take all of a
call's time but its set-up), a peer's is reported only, since it can leave out time that
grows with spp (Dr.Jit's kernel times leave out the wavefront's allocation and tracing).
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass

from manylights.analysis.metrics import time_to_target_detail


@dataclass
class Point:
    spp: int
    wall_s: float
    render_s: float | None   # the renderer's own render-phase timer, None if it has none
    relmse: float


def fixed_cost(points: list[Point], one_spp_walls: list[float]) -> dict:
    """The per-call fixed cost and a sample's cost (seconds per spp of the whole image),
    from wall times (`slope_*`: needs a call above 1 spp) and from the renderer's own timer
    (`own_*`: where every call has one). `one_spp_walls`: repeated 1-spp calls' walls."""
    call_1spp = statistics.median(one_spp_walls)
    largest = max(points, key=lambda p: p.spp)
    out = {"call_1spp_s": call_1spp}
    if largest.spp > 1:
        per_spp = (largest.wall_s - call_1spp) / (largest.spp - 1)
        out.update(slope_per_spp_s=per_spp, slope_fixed_s=call_1spp - per_spp)
    if all(p.render_s is not None for p in points):
        out.update(own_per_spp_s=largest.render_s / largest.spp,
                   own_fixed_s=statistics.median(p.wall_s - p.render_s for p in points))
    if len(out) == 1:
        raise ValueError("no render-phase timer and no call above 1 spp: the fixed cost "
                         "cannot be told from a sample's cost")
    return out


def render_phase(points: list[Point], fixed_s: float | None = None) -> list[float]:
    """Each call's render-phase seconds: its wall time less `fixed_s`, or with fixed_s
    None, the renderer's own timer. Wall less the fixed cost may come out at or below zero
    for a call faster than the line: such a point stays in the record and drops out of
    time-to-target, it is not clamped."""
    if fixed_s is None:
        return [p.render_s for p in points]
    return [p.wall_s - fixed_s for p in points]


def time_to(seconds: list[float], points: list[Point], target: float) -> dict:
    """Time to `target` on the log-log curve through (seconds, relMSE), interpolated
    between measured points, never extrapolated (manylights.analysis.metrics)."""
    d = time_to_target_detail(seconds, [p.relmse for p in points], target)
    return {"seconds": d.seconds, "how": d.how}


def go_on(points: list[Point], stop_below: float, max_call_s: float, max_spp: int) -> bool:
    """Whether the sweep renders the next spp (double the last): not once the last call's
    relMSE is below `stop_below`, nor when the next call (about twice the last's wall
    time) would take longer than `max_call_s`, nor past `max_spp`."""
    last = points[-1]
    return (last.relmse >= stop_below and 2 * last.wall_s <= max_call_s
            and 2 * last.spp <= max_spp)
