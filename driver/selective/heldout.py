"""Held-out decisions (VarianceMap.decisions = "held-out"): how many samples each pixel of
the "auto"-spp regions gets, round after round, decided without its own samples.

Each round estimates every auto pixel's per-sample relative variance a_i as the mean over
its neighbours, the pixel itself left out (maps.held_out_mean): in the first round from the
pilot (times the trial's ratio for a region whose estimator is not the pilot's), later from
every pixel's samples so far (those of the same options where there are any). Levels of
a_i / c_i (c_i: the seconds per sample of its region, measured) at the map's quantiles then
share the round's part of the budget as sqrt(a / c) (allocation.allocate_levels), each
pixel continuing from its own count. A budget in seconds is spent by the measured seconds
per sample, with short passes, a stop after any pass that would end past the budget, and
top-up rounds while time is left.

Why held out: a pixel's count decided from its own samples (as the "own" scheme does) makes
the count depend on the values it averages; a pixel whose first samples missed a rare
bright path looks converged, gets few samples and stays dark, so the image is biased low
(measured: benchmarks/selective_benefit.py, tests/selective/test_heldout.py). Here the map
and the first round depend on the pilot's samples of other pixels only, the pilot's counts
being fixed: a pixel's count is independent of its samples, so its mean is unbiased. A later
round reads the neighbours' samples so far, and their counts came from the first round, in
which this pixel's pilot samples took part (1/24 of each neighbour's estimate): the count
depends on the pixel's own samples only through how many samples its neighbours have, which
changes the noise of their variance estimates but not their expectation; a second-order
dependence, which the tests bound by measurement. What sees every pixel besides are a few
numbers pooled over whole levels and regions (the quantile cuts, the budget's scale, each
region's estimator, chosen on the trial's own samples, and its cost). Every pixel is still
bit for bit the pixel of a full render with its options and final count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from manylights.renderer.accumulate import Accumulator
from manylights.renderer.progress import Progress
from manylights.selective.allocation import allocate_levels
from manylights.selective.clock import Clock, Phase
from manylights.selective.jobs import Job, job_pass_size, render_jobs
from manylights.selective.pilot import Pilot, held_out_pilot, held_out_relvar
from manylights.selective.plan import Plan

# A time budget's top-up rounds: while more than this share of it is left after the
# planned rounds, at most MAX_TOP_UPS of them.
TOP_UP_SHARE = 0.02
MAX_TOP_UPS = 4
# A region's seconds per sample are measured on its own passes once they have rendered at
# least this many samples per pixel of it (before that, the trial's or the pilot's).
MEASURED_SPP = 2
# The later rounds' neighbourhood radius (maps.held_out_mean): the 8 pixels around, each
# with far more samples than the pilot's (a wider one blurs the pixel-level detail that the
# allocation's gain depends on).
LATER_RADIUS = 1


@dataclass
class AutoRegion:
    """An "auto"-spp region as the rounds render it."""
    rid: int
    pixels: np.ndarray        # tile order
    renderer: object
    seed: int
    start: int                # the pilot's samples it keeps (0: it starts afresh)
    seconds_per_sample: float
    ratio: float              # its per-sample relative variance over the pilot's (trial)


@dataclass
class Rounds:
    partial: bool             # stopped by the caller's should_stop
    jobs: list[Job]           # every job the rounds rendered (the fixed regions' included)
    records: list[dict]       # one per round
    samples: int              # samples rendered
    stopped_by_budget: bool   # a pass was cut short by the time budget


def floors(plan: Plan, regions: list[AutoRegion], num_pixels: int) -> dict[int, int]:
    """Each auto region's least count: floor_share of the budget per pixel (of the samples
    per pixel the time budget buys at the region's seconds per sample), and 2 (a variance
    needs two samples), and what it keeps from the pilot."""
    vm = plan.map
    out = {}
    for r in regions:
        if plan.budget_seconds is not None:
            per_pixel = plan.budget_seconds / (num_pixels * max(r.seconds_per_sample, 1e-12))
        else:
            per_pixel = plan.budget
        out[r.rid] = max(2, r.start, math.ceil(vm.floor_share * per_pixel))
    return out


def run_rounds(plan: Plan, regions: list[AutoRegion], fixed: list[Job], acc: Accumulator,
               pilot: Pilot, clock: Clock, width: int, height: int, done_samples: int, *,
               bar: Progress | None, should_stop, pass_size: int | None) -> Rounds:
    """The auto regions' rounds; `fixed`: the fixed-spp regions' jobs, rendered with the
    first round. `done_samples`: samples rendered before (the trial and pilot's)."""
    vm = plan.map
    h, w = height, width
    num_pixels = h * w
    timed = plan.budget_seconds is not None
    if not regions:
        out = render_jobs(fixed, acc, bar=bar, bar_at=done_samples, should_stop=should_stop)
        return Rounds(out.partial, list(fixed), [], out.tally.samples, False)
    pixels = np.concatenate([r.pixels for r in regions]).astype(np.int64)
    region_of = np.concatenate([np.full(len(r.pixels), k) for k, r in enumerate(regions)])
    spans, e = [], 0
    for r in regions:
        spans.append(slice(e, e + len(r.pixels)))
        e += len(r.pixels)
    # Pixels of one options group share a renderer: the later rounds' estimates prefer them.
    group_ids = {}
    group = np.array([group_ids.setdefault(id(regions[k].renderer), len(group_ids))
                      for k in range(len(regions))])[region_of]
    inside = np.zeros(num_pixels, bool)
    inside[pixels] = True
    cost = np.array([r.seconds_per_sample for r in regions], np.float64)
    floor_of = floors(plan, regions, num_pixels)
    floor = np.array([floor_of[r.rid] for r in regions], np.int64)[region_of]
    ratio = np.array([r.ratio for r in regions], np.float64)[region_of]
    first_estimate = held_out_pilot(pilot.acc, pilot.spp, max(vm.smooth, 1), h,
                                    w).ravel()[pixels] * ratio
    fixed_samples = sum((j.spp - j.start) * len(j.pixels) for j in fixed)
    fixed_seconds = sum((j.spp - j.start) * len(j.pixels) * _job_cost(j, pilot) for j in fixed)
    budget_samples = plan.budget * num_pixels if not timed else None
    user_stopped = []

    def user_stop():
        stop = should_stop is not None and should_stop()
        if stop:
            user_stopped.append(True)
        return stop

    stop = clock.stop_with(user_stop) if timed else (user_stop if should_stop else None)
    jobs_by_region: dict[int, list[Job]] = {k: [] for k in range(len(regions))}
    all_jobs: list[Job] = []
    records = []
    samples = 0
    partial = budget_stop = False
    r, top_ups = 1, 0
    while True:
        with Phase(clock, "decisions"):
            counts = acc.count[pixels].astype(np.int64)
            c = cost[region_of]
            if timed:
                left = clock.left() - (fixed_seconds if r == 1 else 0.0)
            else:
                left = (budget_samples - done_samples - fixed_samples
                        - sum(j.rendered() for jl in jobs_by_region.values() for j in jl))
            share = left / max(vm.rounds - r + 1, 1)
            a = first_estimate if r == 1 else _estimate(acc, pixels, counts, group, inside,
                                                        first_estimate, LATER_RADIUS,
                                                        h, w)
            key = a / np.maximum(c, 1e-30)
            cuts = np.quantile(key, list(vm.quantiles)) if len(key) else np.zeros(0)
            level = np.searchsorted(cuts, key, side="left")
            base = np.maximum(counts, floor) if r == 1 else counts
            weight = c if timed else np.ones(len(c))
            rest = share - float(((base - counts) * weight).sum())
            target = base
            if rest > 0:
                target = allocate_levels(level, a, c, base, rest, c if timed else None)
            new = []
            for k, (reg, span) in enumerate(zip(regions, spans)):
                for job in _jobs(reg, counts[span], target[span], cost[k], clock, pass_size):
                    new.append(job)
                    jobs_by_region[k].append(job)
        now = new + (fixed if r == 1 else [])
        t0 = clock.elapsed()
        out = render_jobs(now, acc, bar=bar, bar_at=done_samples + samples, should_stop=stop)
        seconds = clock.elapsed() - t0
        clock.phase("rounds", seconds)
        samples += out.tally.samples
        all_jobs.extend(now)
        for k, reg in enumerate(regions):
            cost[k] = _measured(jobs_by_region[k], len(reg.pixels), cost[k])
        planned = float(((target - counts) * weight).sum())
        records.append({"round": r, "top_up": r > vm.rounds, "samples": int(out.tally.samples),
                        "jobs": len(now), "seconds": seconds,
                        "kernel_seconds": out.tally.kernel_seconds,
                        ("seconds_offered" if timed else "samples_offered"): float(share),
                        ("seconds_planned" if timed else "samples_planned"): planned,
                        "thresholds": [float(t) for t in cuts],
                        "level_spp": [float(target[level == lv].mean()) if (level == lv).any()
                                      else 0.0 for lv in range(len(vm.quantiles) + 1)]})
        if out.partial:
            partial = bool(user_stopped)
            budget_stop = not partial
            break
        r += 1
        if r > vm.rounds:
            if not timed or top_ups >= MAX_TOP_UPS or clock.left() <= TOP_UP_SHARE * plan.budget_seconds:
                break
            top_ups += 1
    return Rounds(partial, all_jobs, records, samples, budget_stop)


def _jobs(reg: AutoRegion, have: np.ndarray, want: np.ndarray, seconds_per_sample: float,
          clock: Clock, pass_size: int | None) -> list[Job]:
    """A round's jobs for one region: each pixel from its count `have` to `want`, the
    pixels grouped by how many samples they add (within a factor of 2), so that a pass
    (one sample range for all its pixels) finds most of its pixels still rendering rather
    than a few with the longest ranges."""
    add = want - have
    sel = add > 0
    if not sel.any():
        return []
    octave = np.floor(np.log2(np.maximum(add, 1))).astype(np.int64)
    jobs = []
    for o in np.unique(octave[sel]):
        part = sel & (octave == o)
        px = reg.pixels[part]          # still in tile order
        ranges = np.column_stack([have[part], want[part]]).astype(np.uint32)
        size = clock.pass_size(len(px), seconds_per_sample,
                               job_pass_size(reg.renderer, px, pass_size))
        jobs.append(Job(reg.rid, reg.renderer, px, int(add[part].max()), reg.seed, size,
                        ranges=ranges))
    return jobs


def _estimate(acc: Accumulator, pixels: np.ndarray, counts: np.ndarray, group: np.ndarray,
              inside: np.ndarray, prior: np.ndarray, radius: int, h: int, w: int) -> np.ndarray:
    """Each auto pixel's a_i for a later round: pilot.held_out_relvar over the auto pixels
    around it with at least two samples, of its own options group where there are any
    such, else of any group, else `prior`."""
    mean, var = acc.mean_and_variance(pixels)
    m = np.zeros((h * w, 3))
    v = np.zeros((h * w, 3))
    m[pixels], v[pixels] = mean, var * counts[:, None]
    m, v = m.reshape(h, w, 3), v.reshape(h, w, 3)
    measured = np.zeros(h * w, bool)
    measured[pixels] = counts >= 2
    a, n = held_out_relvar(m, v, radius, measured.reshape(h, w))
    out = np.where(n.ravel()[pixels] > 0, a.ravel()[pixels], prior)
    if len(np.unique(group)) > 1:
        for g in np.unique(group):
            valid = np.zeros(h * w, bool)
            valid[pixels[group == g]] = True
            valid &= measured
            a, n = held_out_relvar(m, v, radius, valid.reshape(h, w))
            sel = group == g
            a, n = a.ravel()[pixels[sel]], n.ravel()[pixels[sel]]
            out[sel] = np.where(n > 0, a, out[sel])
    return out


def _measured(jobs: list[Job], num_pixels: int, prior: float) -> float:
    """A region's seconds per sample from its jobs, once they rendered MEASURED_SPP samples
    per pixel of it; `prior` before."""
    n = sum(j.rendered() for j in jobs)
    if n >= MEASURED_SPP * num_pixels and n > 0:
        return sum(j.tally.seconds for j in jobs) / n
    return prior


def _job_cost(job: Job, pilot: Pilot) -> float:
    """Seconds per sample of a fixed region's job, as the trial or pilot measured them."""
    i = pilot.trial_of(job.renderer.options)
    if job.renderer.options == pilot.options or i is None:
        return pilot.seconds_per_sample
    return pilot.trials[i].seconds_per_sample
