"""A selective or adaptive render's clock: its render time apart from its start-up (the
scene's upload, program builds and their first launches, which a time budget does not
pay for), the seconds of each phase, and the stop of a time budget.

A time budget is kept by planning with measured seconds per sample, passes short against
the budget, and a stop asked after every pass: it stops when the time left is less than
half the last pass took, so a render ends within about half a pass of its budget.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

# A pass under a time budget lasts about this share of the budget at most (measured
# seconds per sample), so that the stop after a pass lands close to the budget.
PASS_SHARE = 0.01
# The time a render keeps back for what follows its last pass (the image's mean and
# variance, the records): this share of the budget, at least FINISH_SECONDS.
FINISH_SHARE = 0.005
FINISH_SECONDS = 0.01


@dataclass
class Clock:
    """Render seconds since `start()`, less the start-up spent since (programs built on
    first use); `budget`: seconds of render time (None: no time budget)."""
    budget: float | None = None
    startup: float = 0.0                          # seconds of start-up, in all
    phases: dict = field(default_factory=dict)    # seconds per phase of the render
    _t0: float | None = None
    _startup0: float = 0.0                        # start-up before start()
    _last: float = 0.0                            # elapsed at the last stop check

    def start(self) -> "Clock":
        self._t0 = time.perf_counter()
        self._startup0 = self.startup
        self._last = 0.0
        return self

    @property
    def started(self) -> bool:
        return self._t0 is not None

    def elapsed(self) -> float:
        """Render seconds so far (0 before start)."""
        if self._t0 is None:
            return 0.0
        return time.perf_counter() - self._t0 - (self.startup - self._startup0)

    def add_startup(self, seconds: float) -> None:
        self.startup += seconds

    @property
    def finish_reserve(self) -> float:
        return max(FINISH_SECONDS, FINISH_SHARE * self.budget) if self.budget else 0.0

    def left(self) -> float:
        """Seconds of the budget left for passes (the finish kept back); inf without one."""
        if self.budget is None:
            return math.inf
        return self.budget - self.finish_reserve - self.elapsed()

    def overdue(self) -> bool:
        """Asked after every pass: True once less time is left than half what the last
        pass took (the interval between two asks)."""
        now = self.elapsed()
        dt, self._last = now - self._last, now
        return self.budget is not None and self.left() < 0.5 * dt

    def stop_with(self, should_stop):
        """A should_stop for the pass loop: the caller's, or the budget's."""
        if self.budget is None:
            return should_stop
        self._last = self.elapsed()
        return lambda: bool(should_stop is not None and should_stop()) or self.overdue()

    def pass_size(self, num_pixels: int, seconds_per_sample: float, default: int) -> int:
        """`default` samples per pixel per pass, fewer under a time budget so that a pass
        lasts about PASS_SHARE of it."""
        if self.budget is None or not seconds_per_sample > 0 or num_pixels <= 0:
            return default
        fit = int(PASS_SHARE * self.budget / (num_pixels * seconds_per_sample))
        return max(1, min(default, fit))

    def phase(self, name: str, seconds: float) -> None:
        self.phases[name] = self.phases.get(name, 0.0) + seconds

    def record(self) -> dict:
        render = self.elapsed()
        out = {"budget_seconds": self.budget, "render_seconds": render,
               "startup_seconds": self.startup, "phases": dict(self.phases)}
        if self.budget:
            out["relative_to_budget"] = render / self.budget
        return out


class Phase:
    """`with Phase(clock, "trial"):` adds the block's render seconds to the clock's phase."""

    def __init__(self, clock: Clock, name: str):
        self.clock, self.name = clock, name

    def __enter__(self):
        self.t0 = self.clock.elapsed()
        return self

    def __exit__(self, *exc):
        self.clock.phase(self.name, self.clock.elapsed() - self.t0)
        return False
