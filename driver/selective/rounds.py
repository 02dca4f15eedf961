"""A variance plan's rounds after the first (VarianceMap.rounds): every "auto"-spp pixel's
relative variance is estimated again from all its samples, and the next round's samples go
by quantile levels of it (allocation.allocate_levels). A pixel keeps its region and
estimator, and continues from its own sample count, so it is still bit for bit the same
pixel of a full render with its final count."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manylights.renderer.accumulate import Accumulator
from manylights.renderer.progress import Progress
from manylights.selective.allocation import allocate_levels
from manylights.selective.jobs import Job, job_pass_size, render_jobs
from manylights.selective.maps import box_filter, relative_variance
from manylights.selective.pilot import RegionStatistics
from manylights.selective.plan import Plan


@dataclass
class Rounds:
    partial: bool              # stopped by should_stop
    jobs: list[Job]            # the rounds' jobs, in order
    records: list[dict]        # one per round rendered
    samples: int               # samples rendered by the rounds


def _seconds_per_sample(first: Job, stats: RegionStatistics) -> float:
    """A region's device seconds per sample: measured on its first round where that rendered
    enough samples to be worth it, else the trial's estimate."""
    rendered = first.rendered()
    if rendered >= 4 * len(first.pixels) and first.tally.kernel_seconds > 0:
        return first.tally.kernel_seconds / rendered
    return stats.seconds_per_sample


def refine(plan: Plan, jobs: list[Job], acc: Accumulator, stats: dict[int, RegionStatistics],
           groups: dict, width: int, height: int, budget_samples: int, done_samples: int, *,
           bar: Progress | None, bar_at: int, should_stop, pass_size: int | None) -> Rounds:
    """Rounds 2 .. VarianceMap.rounds of the regions in `stats` (those with "auto" spp),
    after their first round's `jobs`: each round estimates every such pixel's per-sample
    relative variance a_i again from all its samples, cuts the (smoothed) a_i / c_i at the
    map's quantiles into levels and gives the levels' pixels new samples as sqrt(a / c). c_i:
    seconds per sample of the pixel's region. The budget counts `done_samples` (the
    pilot's) and the samples every job, of the first round and of the rounds, rendered."""
    vm = plan.map
    h, w = height, width
    rids = sorted(rid for rid in stats if rid in groups)
    first = {}
    for j in jobs:
        first.setdefault(j.rid, j)
    pixels = np.concatenate([groups[rid] for rid in rids])
    region_of = np.concatenate([np.full(len(groups[rid]), k) for k, rid in enumerate(rids)])
    ends = np.cumsum([len(groups[rid]) for rid in rids])
    spans = [slice(e - len(groups[rid]), e) for rid, e in zip(rids, ends)]   # in `pixels`
    cost = np.array([_seconds_per_sample(first[rid], stats[rid]) for rid in rids])
    inside = np.zeros(h * w, bool)
    inside[pixels] = True
    records, partial, samples, later = [], False, 0, []
    for r in range(2, vm.rounds + 1):
        spent = done_samples + sum(j.rendered() for j in [*jobs, *later])
        # This round's share of what is left: an equal part for it and each round after it.
        left = (budget_samples - spent) / (vm.rounds - r + 1)
        counts = acc.count[pixels].astype(np.int64)
        mean, var = acc.mean_and_variance(pixels)
        relvar = relative_variance(mean, var) * counts
        c = cost[region_of]
        # Smoothed over the auto pixels only: the others' variance is not this allocation's.
        key = np.zeros(h * w)
        key[pixels] = relvar / c
        smooth = box_filter(key.reshape(h, w), vm.refine_smooth)
        if not inside.all():
            weight = box_filter(inside.reshape(h, w).astype(np.float64), vm.refine_smooth)
            smooth = smooth / np.maximum(weight, 1e-12)
        smooth = smooth.ravel()[pixels]
        cuts = np.quantile(smooth, list(vm.quantiles))
        level = np.searchsorted(cuts, smooth, side="left")
        target = allocate_levels(level, relvar, c, counts, left)
        new = []
        for rid, span in zip(rids, spans):
            have, want = counts[span], target[span]
            sel = want > have
            if not sel.any():
                continue
            j0 = first[rid]
            # One job per region: each pixel continues from its own count (ranges).
            px = pixels[span][sel]     # still in tile order: groups' lists are
            ranges = np.column_stack([have[sel], want[sel]]).astype(np.uint32)
            new.append(Job(rid, j0.renderer, px, int((want[sel] - have[sel]).max()),
                           j0.seed, job_pass_size(j0.renderer, px, pass_size), ranges=ranges))
        out = render_jobs(new, acc, bar=bar, bar_at=bar_at + samples, should_stop=should_stop)
        partial = out.partial
        samples += out.tally.samples
        later.extend(new)
        records.append({"round": r, "samples": int(out.tally.samples), "jobs": len(new),
                        "smooth": vm.refine_smooth, "thresholds": [float(t) for t in cuts],
                        "level_spp": [float(target[level == lv].mean()) if (level == lv).any()
                                      else 0.0 for lv in range(len(vm.quantiles) + 1)],
                        "kernel_seconds": sum(j.tally.kernel_seconds for j in new),
                        "samples_offered": float(left)})
        if partial:
            break
    return Rounds(partial, later, records, samples)
