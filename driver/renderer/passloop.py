"""The one pass loop: every render is a scheduler that hands passes to `run_passes`.

A pass is (renderer, seed, first sample index, count, pixels or None, per-item sample
ranges or None) and the sink its samples merge into. Plain and resumed renders, each region
and round of a selective render, each level of an adaptive one and the passes of a
distributed one are all run here, so the checks, the float64 merge in sample order, the
kernel seconds and counters, the progress bar and the interruption are written once:

- every pass is checked before it runs (seeds and sample indices are 32-bit);
- a pass merges into its Sink: the float64 sums on the device where the renderer has
  render_pass_sums, else the host's Accumulator, one sample index at a time, so the sums
  do not depend on how samples were grouped into passes;
- passes merge in the order the scheduler gave them (an executor that renders them
  elsewhere, such as a cluster's, holds those that finish early);
- `should_stop()` is asked after every merged pass; yes ends the loop there (passes already
  running elsewhere are merged first), and the loop is partial if the schedule had more.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Iterable, Iterator

import numpy as np

from manylights.errors import ManylightsError
from manylights.renderer.accumulate import Accumulator
from manylights.renderer.passes import DROPPED_COUNTERS, DeviceSums, PassResult, pass_counts
from manylights.renderer.progress import Progress

# Seeds and sample indices are 32-bit on the device.
MAX_SAMPLES = 2**32


def check_spp(spp) -> int:
    """`spp` as an int, if a render can take that many samples per pixel."""
    spp = int(spp)
    if spp < 1:
        raise ManylightsError(f"spp must be at least 1 (got {spp})")
    if spp > MAX_SAMPLES:  # fail now, not after 2^32 samples
        raise ManylightsError(f"spp must be at most 2^32 = {MAX_SAMPLES} (got {spp})")
    return spp


def check_indices(seed: int, sample0: int, count: int) -> None:
    if count < 1:
        raise ValueError("a pass needs at least one sample")
    if not (0 <= sample0 and sample0 + count <= MAX_SAMPLES and 0 <= seed < MAX_SAMPLES):
        raise ManylightsError("seed and sample indices must fit in 32 bits")


def start_accumulator(num_pixels: int, spp: int, accumulator: Accumulator | None = None,
                      start_sample: int = 0) -> Accumulator:
    """The accumulators a render of `spp` samples per pixel adds to: new ones, or, resuming
    at `start_sample`, those holding samples 0 .. start_sample - 1 of every pixel."""
    if accumulator is None:
        if start_sample != 0:
            raise ManylightsError("resuming at a sample index needs the accumulators")
        return Accumulator(num_pixels)
    if accumulator.num_pixels != num_pixels or not 0 <= start_sample < spp:
        raise ManylightsError(f"cannot resume: {accumulator.num_pixels} pixels, next sample "
                              f"{start_sample}, for a {num_pixels}-pixel render of {spp} spp")
    return accumulator


def sample_passes(start: int, end: int, pass_size: int) -> Iterator[tuple[int, int]]:
    """(first sample, count) of passes of `pass_size` covering start .. end - 1, made as
    pulled: a render until a time budget is spent asks for up to 2^32 - 1 samples."""
    return ((s0, min(pass_size, end - s0)) for s0 in range(start, end, pass_size))


class Sink:
    """Where passes' samples merge, in float64 and in sample order: `acc`, or its copy on
    the device while passes run (DeviceSums, made at the first pass, read back by
    `finish`) when `device` (a Renderer of the same device scene) is given. `by_item`: the
    accumulators are indexed by place in each pass's pixel list, not by pixel."""

    def __init__(self, acc: Accumulator, device=None, by_item: bool = False):
        self.acc = acc
        self.device = device
        self.by_item = by_item
        self._sums: DeviceSums | None = None

    def render(self, p: "Pass") -> PassResult:
        """Render pass `p` on its renderer's device and merge it here."""
        r = p.renderer
        if self.device is not None:
            if self._sums is None:
                self._sums = DeviceSums(self.device, self.acc)
            return r.run_pass_sums(self._sums, p.seed, p.sample0, p.count, p.pixels,
                                   by_item=self.by_item, ranges=p.ranges)
        res = r.run_pass(p.seed, p.sample0, p.count, p.pixels, ranges=p.ranges)
        self.merge(p, res.samples)
        return res

    def merge(self, p: "Pass", samples: np.ndarray) -> None:
        """Merge the samples of pass `p`, rendered anywhere, into the host's accumulators."""
        if self.device is not None:
            raise ManylightsError("a sink on the device merges only the passes it renders")
        index = None if self.by_item else p.pixels
        self.acc.add(samples, index, p.counts)

    def finish(self) -> Accumulator:
        """The accumulators, the device's sums read back into them."""
        if self._sums is not None:
            self._sums.read_back()
            self._sums = None
        return self.acc


@dataclass(frozen=True, eq=False)
class Pass:
    """Samples sample0 .. sample0 + count - 1 of each pixel of `pixels` (None: every pixel
    of the sink), with `seed`, on `renderer`; with `ranges` ((pixels, 2) first sample, end),
    pixel i's samples first_i + sample0 .. before end_i (passes.pass_counts). `renderer` is
    a Renderer, or what the executor that runs the pass renders with. `tally`: what the
    scheduler's job adds this pass's numbers to, besides the loop's total."""
    renderer: object
    seed: int
    sample0: int
    count: int
    sink: Sink
    pixels: np.ndarray | None = None
    ranges: np.ndarray | None = None
    tally: "Tally | None" = None

    @property
    def num_items(self) -> int:
        return self.sink.acc.num_pixels if self.pixels is None else len(self.pixels)

    @cached_property
    def counts(self) -> np.ndarray | None:
        """Per item, how many of the pass's `count` samples it renders (None: all)."""
        return None if self.ranges is None else pass_counts(self.ranges, self.sample0, self.count)

    @cached_property
    def samples(self) -> int:
        """Samples the pass renders."""
        if self.ranges is None:
            return self.count * self.num_items
        return int(self.counts.sum())


@dataclass
class Tally:
    """What merged passes add up to (a render's, or one job's of a scheduler)."""
    passes: int = 0
    samples: int = 0
    kernel_seconds: float = 0.0
    seconds: float = 0.0          # wall seconds of the passes (render and merge)
    shadow_rays: int = 0
    shadow_rays_blocked: int = 0
    dropped: dict = field(default_factory=lambda: dict.fromkeys(DROPPED_COUNTERS, 0))
    end: int = 0                  # where the last merged pass's sample indices end

    def add(self, p: Pass, res: PassResult, seconds: float) -> None:
        self.passes += 1
        self.samples += p.samples
        self.kernel_seconds += res.kernel_seconds
        self.seconds += seconds
        self.shadow_rays += res.shadow_rays
        self.shadow_rays_blocked += res.counters.get("shadow_rays_blocked", 0)
        for name, v in res.dropped.items():
            self.dropped[name] = self.dropped.get(name, 0) + v
        self.end = p.sample0 + p.count


def shadow_ray_record(cast: int, blocked: int, wall: float) -> dict:
    """A run record's shadow-ray fields: how many were cast, how fast, how many were blocked,
    and the share that reached their light."""
    return {"shadow_rays": cast, "shadow_rays_per_second": cast / wall if wall > 0 else 0.0,
            "shadow_rays_blocked": blocked,
            "visible_share": 1.0 - blocked / cast if cast else None}


@dataclass
class LoopResult:
    partial: bool     # stopped by should_stop with passes left
    tally: Tally      # what every merged pass adds up to
    seconds: float    # wall seconds of the loop


# An executor takes `pull` (the next pass, None when there are no more) and yields
# (pass, result, wall seconds) for each pass in the order pulled, merged into its sink.
Executor = Callable[[Callable[[], "Pass | None"]], Iterator[tuple[Pass, PassResult, float]]]


def render_here(pull) -> Iterator[tuple[Pass, PassResult, float]]:
    """The executor of this process: each pass on its renderer's device, one at a time."""
    while (p := pull()) is not None:
        t0 = time.perf_counter()
        res = p.sink.render(p)
        yield p, res, time.perf_counter() - t0


def run_passes(schedule: Iterable[Pass], *, executor: Executor = render_here,
               bar: Progress | None = None, bar_at: int = 0,
               bar_step: Callable[[Pass], int] | None = None,
               should_stop=None) -> LoopResult:
    """Run the passes of `schedule`, pulled one at a time (a scheduler may be a generator
    that decides its next pass when asked), merge them, and finish their sinks. `bar` moves
    from `bar_at` by bar_step(pass) (default: its samples) as passes merge."""
    t0 = time.perf_counter()
    passes = iter(schedule)
    total = Tally()
    sinks: dict[int, Sink] = {}
    ends: dict[int, int] = {}     # per tally, where its last pulled pass ends
    stopping = False
    step = bar_step or (lambda p: p.samples)
    shown = bar_at

    def pull() -> Pass | None:
        if stopping:
            return None
        p = next(passes, None)
        if p is not None:
            check_indices(p.seed, p.sample0, p.count)
            if p.tally is not None:
                # A job's passes in sample order, or its pixels are not a full render's.
                if p.sample0 < ends.get(id(p.tally), 0):
                    raise ManylightsError(f"passes out of sample order (sample {p.sample0} "
                                          f"after {ends[id(p.tally)]})")
                ends[id(p.tally)] = p.sample0 + p.count
            sinks.setdefault(id(p.sink), p.sink)
        return p

    results = executor(pull)
    try:
        for p, res, seconds in results:
            total.add(p, res, seconds)
            if p.tally is not None:
                p.tally.add(p, res, seconds)
            if bar is not None:
                shown += step(p)
                bar.update(shown, total.samples / max(time.perf_counter() - t0, 1e-9))
            if not stopping and should_stop is not None and should_stop():
                stopping = True
    finally:
        results.close()
    for s in sinks.values():
        s.finish()
    partial = stopping and next(passes, None) is not None
    return LoopResult(partial, total, time.perf_counter() - t0)
