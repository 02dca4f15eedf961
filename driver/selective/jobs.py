"""A selective render's jobs and their scheduler over the one pass loop.

A job is a region (or a trial's, a pilot's, a later round's or an adaptive level's share of
the image) rendered with one Renderer: its pixel list is one pass after another of that
Renderer, so a work-group runs one estimator. Regions with the same RenderOptions share a
Renderer (one program per distinct options, built once and cached: a new map never
recompiles), and all Renderers share one DeviceScene. `render_jobs` interleaves the jobs'
passes, the least advanced job first, so the progress bar moves evenly.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field

import numpy as np

from manylights.errors import ManylightsError
from manylights.renderer.accumulate import Accumulator
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import (LOCAL_SIZE, DeviceScene, DeviceSums, Renderer,
                                        default_pass_size)
from manylights.renderer.passloop import LoopResult, Pass, Sink, Tally, run_passes
from manylights.renderer.progress import Progress
from manylights.scene.model import Scene
from manylights.selective.records import options_record


# Renderers whose kernels have been launched once (PoCL makes a kernel's machine code at
# its first launch), with the seconds of their smallest trial (PROBE_PIXELS pixels x
# PROBE_SAMPLES samples, timed after that launch): a warm-up's seconds are start-up, not
# render time, and a trial that could not afford even that much of a candidate skips it.
_WARM: "weakref.WeakKeyDictionary[Renderer, float]" = weakref.WeakKeyDictionary()
PROBE_PIXELS = 8
PROBE_SAMPLES = 4


def warm_up(renderer: Renderer) -> None:
    """Launch each of the renderer's kernels once, on a few pixels into accumulators of
    their own (nothing of the image), and time the smallest trial, unless done before."""
    if renderer in _WARM:
        return
    pixels = renderer.all_pixels[:min(LOCAL_SIZE, renderer.num_pixels)]
    renderer.run_pass(0, 0, 1, pixels)
    if renderer.sums_kernel is not None:
        sums = DeviceSums(renderer, Accumulator(len(pixels)))
        renderer.run_pass_sums(sums, 0, 0, 1, pixels, by_item=True)
    probe = pixels[:PROBE_PIXELS]
    t0 = time.perf_counter()
    renderer.run_pass(0, 0, PROBE_SAMPLES, probe)
    _WARM[renderer] = time.perf_counter() - t0


def probe_seconds(renderer: Renderer) -> float | None:
    """The seconds of the renderer's smallest trial (warm_up), None if not warmed up."""
    return _WARM.get(renderer)


class Renderers:
    """One Renderer per distinct RenderOptions, all on one DeviceScene; and the record of
    each options' program (computed once: it reads every kernel source). A renderer is
    built and warmed up (warm_up) on first use; those seconds are added to `clock`'s
    start-up, so that they do not count as render time."""

    def __init__(self, scene: Scene, device_scene: DeviceScene, clock=None):
        self.scene, self.ds = scene, device_scene
        self.clock = clock
        self.by_options: dict[RenderOptions, Renderer] = {}
        self._records: dict[RenderOptions, dict] = {}

    def get(self, options: RenderOptions) -> Renderer:
        r = self.by_options.get(options)
        if r is None:
            t0 = time.perf_counter()
            r = self.by_options[options] = self.ds.renderer(options)
            warm_up(r)
            if self.clock is not None:
                self.clock.add_startup(time.perf_counter() - t0)
        return r

    def record(self, options: RenderOptions) -> dict:
        if options not in self._records:
            r = self.by_options.get(options)
            self._records[options] = options_record(self.scene, options,
                                                    r.spec if r is not None else None)
        return dict(self._records[options])


@dataclass
class Job:
    """Samples start .. spp - 1 of `pixels` with `renderer` and `seed`, `pass_size` per pass.
    `start`: samples the pixels had when the job was made (kept from the pilot or an earlier
    level). `slots`: where the pixels' samples go in the accumulator (None: at the pixel
    indices). `ranges`: per pixel (first sample, end), for pixels whose counts differ in
    one job; start and spp then count from each pixel's first sample (Renderer.run_pass)."""
    rid: int
    renderer: Renderer
    pixels: np.ndarray
    spp: int
    seed: int
    pass_size: int
    start: int = 0
    slots: np.ndarray | None = None
    ranges: np.ndarray | None = None
    tally: Tally = field(default_factory=Tally)   # its merged passes
    scheduled: int = field(init=False)            # where its next pass starts

    def __post_init__(self):
        self.scheduled = self.start

    @property
    def done(self) -> int:
        """Where the job's merged samples end (start before any pass)."""
        return self.tally.end if self.tally.passes else self.start

    def rendered(self) -> int:
        """Samples rendered by the job so far (kept ones not counted)."""
        return self.tally.samples


def job_pass_size(renderer: Renderer, pixels: np.ndarray, pass_size: int | None) -> int:
    """`pass_size`, or the default for a pass over these pixels."""
    return pass_size or default_pass_size(renderer.scene, renderer.options, len(pixels))


def as_options(options: RenderOptions | str | None) -> RenderOptions:
    if isinstance(options, str):
        options = RenderOptions(estimator=options)
    return (options or RenderOptions()).validate()


def device_scene_for(scene: Scene, device, device_scene) -> DeviceScene:
    if device_scene is None:
        return DeviceScene(scene, device)
    if device_scene.scene is not scene:
        raise ManylightsError("device_scene holds another scene")
    return device_scene


_FIELDS = ("sum", "sum_sq", "count")


def _schedule(jobs: list[Job], sinks: list[Sink]):
    """The jobs' passes, each time one of the least advanced job (by share of its samples,
    then region id)."""
    while True:
        live = [k for k, j in enumerate(jobs) if j.scheduled < j.spp]
        if not live:
            return
        k = min(live, key=lambda k: (jobs[k].scheduled / jobs[k].spp, jobs[k].rid))
        j = jobs[k]
        count = min(j.pass_size, j.spp - j.scheduled)
        p = Pass(j.renderer, j.seed, j.scheduled, count, sinks[k], j.pixels, j.ranges,
                 tally=j.tally)
        j.scheduled += count
        yield p


def render_jobs(jobs: list[Job], acc: Accumulator, *, bar: Progress | None = None,
                bar_at: int = 0, bar_step=None, should_stop=None) -> LoopResult:
    """Interleave the jobs' passes through the pass loop, into `acc`.

    Where the device keeps the sums (every job's renderer has render_pass_sums and the jobs'
    pixels are the accumulator's own indices), one copy of `acc` on the device serves all
    the jobs, indexed by pixel: uploaded once and read back once, whatever the number of
    jobs. Otherwise each job accumulates in accumulators of its own, in the order of its
    pixel list, moved out of `acc` at the start and back at the end: adding a pass to a
    scattered pixel list in place costs about 5 times a contiguous add (numpy's fancy
    indexing), which is a third of a sample's device time. The sums are the same float64
    additions in the same order either way."""
    shared = bool(jobs) and all(j.renderer.sums_kernel is not None and j.slots is None
                                for j in jobs)
    if shared:
        sinks = [Sink(acc, jobs[0].renderer)] * len(jobs)
    else:
        index = [j.pixels if j.slots is None else j.slots for j in jobs]
        sinks = []
        for j, i in zip(jobs, index):
            a = Accumulator(len(i))
            for name in _FIELDS:
                getattr(a, name)[:] = getattr(acc, name)[i]
            sinks.append(Sink(a, j.renderer if j.renderer.sums_kernel is not None else None,
                              by_item=True))
    out = run_passes(_schedule(jobs, sinks), bar=bar, bar_at=bar_at, bar_step=bar_step,
                     should_stop=should_stop)
    if not shared:
        for i, s in zip(index, sinks):
            for name in _FIELDS:
                getattr(acc, name)[i] = getattr(s.acc, name)
            acc.nonfinite += s.acc.nonfinite
    return out
