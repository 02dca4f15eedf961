"""A renderer's error-against-time sweep and its per-call cost, from measured points.
Pure Python (tested in tests/benchmarks/test_peers.py).

A point is one render call: its spp, its wall seconds, the render-phase seconds of the
renderer's own timer where it has one (ours: kernel seconds, plus the learning's host time
for `learned`; Mitsuba: Dr.Jit's kernel execution times; LuxCore: its render-engine time;
Cycles: none) and its relMSE against the shared reference.

A call's fixed cost is what it takes whatever its spp: tracing, code generation, scene
sync, session start. Where the renderer times its render phase, it is the call's wall time
less that (the median over the calls); where it does not, it is the 1-spp call's time less
one sample's time, a sample's time being the slope between the 1-spp call and the largest
call: t(spp) = fixed + spp * per_sample through those two points. The render phase of a
call without a timer of its own is then its wall time less the fixed cost.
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
    """The per-call fixed cost and a sample's render-phase cost (per pixel sample of the
    whole image: seconds per spp). `one_spp_walls`: wall times of repeated 1-spp calls."""
    call_1spp = statistics.median(one_spp_walls)
    largest = max(points, key=lambda p: p.spp)
    if all(p.render_s is not None for p in points):
        fixed = statistics.median(p.wall_s - p.render_s for p in points)
        per_spp = largest.render_s / largest.spp
        how = "wall - own render-phase timer (median over calls)"
    elif largest.spp > 1:
        per_spp = (largest.wall_s - call_1spp) / (largest.spp - 1)
        fixed = call_1spp - per_spp
        how = f"1-spp call - one sample (slope from 1 to {largest.spp} spp)"
    else:
        raise ValueError("no render-phase timer and no call above 1 spp: the fixed cost "
                         "cannot be told from a sample's cost")
    return {"call_1spp_s": call_1spp, "fixed_s": fixed, "per_spp_s": per_spp, "how": how}


def render_phase(points: list[Point], fixed_s: float) -> list[float]:
    """Each call's render-phase seconds: its own timer's, else its wall time less the fixed
    cost (which may come out at or below zero for a call faster than the fitted line:
    such a point is kept in the record and dropped from time-to-target, not clamped)."""
    return [p.render_s if p.render_s is not None else p.wall_s - fixed_s for p in points]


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
