"""A variance map's trial and pilot: before the regions are rendered, each estimator
candidate renders a few samples of a grid of trial pixels (the trial), then the pilot's
options render a few samples of every pixel (the pilot), whose relative variance, smoothed
and cut at quantiles, is the region map. manylights.selective.budget and
manylights.selective.heldout decide the rest from what is measured here.

The trial's cost is bounded: its seconds are at most VarianceMap.trial_share of the budget,
an equal part for each candidate. A candidate whose smallest trial, timed at start-up
(jobs.warm_up), would take longer than its part is skipped, and said so; each other one
first renders a probe of a few trial pixels, which measures its seconds per sample, then as
many more as its part allows, in the trial's list order (a fixed shuffle of the grid, so
that any first part of it covers the whole image). With held-out decisions the trial's samples are a stream of their own
(another seed): the image never uses them, and nothing the trial decides depends on the
samples a pixel keeps."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from manylights.lights.registry import get as get_estimator
from manylights.renderer.accumulate import Accumulator
from manylights.renderer.options import RenderOptions
from manylights.renderer.progress import Progress
from manylights.scene.model import Scene
from manylights.selective.allocation import (Trial, choice_flip_rate, choose_estimators,
                                             image_tile_order, morton_code, option_label,
                                             trial_pixels)
from manylights.selective.clock import Clock, Phase
from manylights.selective.jobs import (PROBE_PIXELS as SMALLEST_PIXELS, PROBE_SAMPLES,
                                       Job, Renderers, job_pass_size, probe_seconds,
                                       render_jobs)
from manylights.selective.maps import box_filter, held_out_mean, id_dtype, relative_variance
from manylights.selective.plan import Plan

# After its probe, each candidate renders the rest of its trial pixels in this many chunks,
# the candidates taking turns, so that other work on the device slows them alike.
TRIAL_ROUNDS = 2
# Trial pixels of a candidate's probe, divided by its relative cost (registry) but at least
# PROBE_MIN: the probe measures seconds per sample before the trial's share is known.
PROBE_PIXELS = 64
PROBE_MIN = 8
# Held-out decisions: the trial's seed is the image's plus this (a stream of its own).
TRIAL_SEED_OFFSET = 0x9E3779B9
# The fixed shuffle of the trial grid.
TRIAL_ORDER_KEY = 0x7121A1


@dataclass
class Pilot:
    """What a variance map's pilot (and its estimator trial) leaves for the plan."""
    options: RenderOptions
    acc: Accumulator                 # the pilot's samples 0 .. spp - 1 of every pixel
    spp: int
    per_sample_relvar: np.ndarray    # (pixels,) the pilot's a_i
    region_map: np.ndarray
    seconds_per_sample: float        # the pilot's options' seconds per sample
    trials: list[Trial]
    trial_raw: list[dict]            # each trial's candidate as the plan gives it
    trial_pixels: np.ndarray
    samples: int                     # samples rendered, trial included
    record: dict
    held_out: bool = False           # the trial's samples are not the image's

    def trial_of(self, options: RenderOptions) -> int | None:
        """The index of the trial of `options`, None if no candidate has them."""
        return next((i for i, t in enumerate(self.trials) if t.options == options), None)


@dataclass
class RegionStatistics:
    """A region's mean per-sample relative variance and seconds per sample."""
    relvar_per_sample: float
    seconds_per_sample: float


def region_statistics(o: RenderOptions, pixels: np.ndarray, pilot: Pilot) -> RegionStatistics:
    """A region's statistics with options o, from the pilot (o are the pilot's options: every
    pixel of the region) or the trial (o are a candidate's: the region's trial pixels, else
    all trial pixels); options neither measured are taken to behave as the pilot's."""
    i = pilot.trial_of(o)
    if o == pilot.options or i is None:
        return RegionStatistics(float(pilot.per_sample_relvar[pixels].mean()),
                                pilot.seconds_per_sample)
    t = pilot.trials[i]
    where = np.isin(pilot.trial_pixels, pixels) & np.isfinite(t.per_sample_relvar)
    a = t.per_sample_relvar[where] if where.any() else \
        t.per_sample_relvar[np.isfinite(t.per_sample_relvar)]
    return RegionStatistics(float(a.mean()), t.seconds_per_sample)


def trial_ratio(o: RenderOptions, pixels: np.ndarray, pilot: Pilot) -> float:
    """How much higher options o's per-sample relative variance is than the pilot's, on
    the trial pixels among `pixels` both rendered (all both rendered if none): 1 for the
    pilot's options or options no candidate has."""
    i, k = pilot.trial_of(o), pilot.trial_of(pilot.options)
    if o == pilot.options or i is None or k is None:
        return 1.0
    a, b = pilot.trials[i].per_sample_relvar, pilot.trials[k].per_sample_relvar
    both = np.isfinite(a) & np.isfinite(b)
    where = both & np.isin(pilot.trial_pixels, pixels)
    if where.sum() < 8:
        where = both
    den = float(b[where].sum())
    return float(a[where].sum()) / den if den > 0 else 1.0


@dataclass
class _TrialRun:
    candidates: list[RenderOptions]
    raw: list[dict]                  # each candidate as the plan gives it
    pixels: np.ndarray               # the trial pixels, in the trial's list order
    accs: list[Accumulator]          # each candidate's samples of the trial pixels
    rendered: list[int]              # how many of `pixels` (the first ones) each rendered
    trials: list[Trial]
    records: list[dict]
    samples: int
    seed: int
    share_seconds: float             # each candidate's bound


def _pooled_mean(accs: list[Accumulator], n: int) -> np.ndarray:
    """Each trial pixel's mean over every candidate's samples of it. A candidate's relative
    variance is its variance over this mean squared, not over its own mean: with a few
    samples, a candidate's own mean rises with the rare bright sample that raises its
    variance, and the ratio of the two then hides how rare and bright it was (uniform on
    many lights looked as good as the tree)."""
    total = np.zeros((n, 3))
    count = np.zeros(n)
    for acc in accs:
        total += acc.sum[:n]
        count += acc.count[:n]
    return total / np.maximum(count, 1)[:, None]


def trial_order(width: int, height: int, stride: int) -> np.ndarray:
    """The trial grid (allocation.trial_pixels) in a fixed shuffled order."""
    grid = trial_pixels(width, height, stride)
    return grid[np.random.default_rng(TRIAL_ORDER_KEY).permutation(len(grid))]


def _probe_pixels(o: RenderOptions, scene: Scene, n: int) -> int:
    cost = get_estimator(o.estimator).relative_cost(max(len(scene.lights), 1), o)
    return min(n, max(PROBE_MIN, PROBE_PIXELS // max(cost, 1)))


def _trial(plan: Plan, scene: Scene, default: RenderOptions, renderers: Renderers, seed: int,
           pass_size: int | None, bar: Progress, budget_seconds_at) -> _TrialRun:
    """`budget_seconds_at(seconds_per_sample)`: the budget in seconds, for a samples budget
    at that cost per sample (the candidates' median probed)."""
    vm = plan.map
    w, h = scene.sensor.width, scene.sensor.height
    pairs = vm.candidates(default)
    raw, cands = [c for c, _ in pairs], [o for _, o in pairs]
    order = trial_order(w, h, vm.trial_stride) if cands else np.zeros(0, np.uint32)
    tseed = (seed + TRIAL_SEED_OFFSET) % 2**32 if vm.held_out else seed
    accs = [Accumulator(len(order)) for _ in cands]
    rendered = [0] * len(cands)
    jobs = [[] for _ in cands]
    samples = 0

    def render_chunk(i, end):
        nonlocal samples
        r = renderers.get(cands[i])
        slots = np.arange(rendered[i], end)
        # In tile order on the device (neighbours share BVH nodes); slots follow the pixels.
        sort = np.argsort(morton_code(order[slots], w), kind="stable")
        slots = slots[sort]
        job = Job(-1, r, order[slots], vm.pilot_spp, tseed,
                  job_pass_size(r, slots, pass_size), slots=slots)
        samples += render_jobs([job], accs[i], bar=bar, bar_at=samples).tally.samples
        jobs[i].append(job)
        rendered[i] = end

    # Each candidate's smallest trial, as timed at start-up: its seconds per sample for a
    # budget in samples, and whether the candidate's part of the trial can afford it.
    smallest = [probe_seconds(renderers.get(o)) for o in cands]
    smallest = [math.inf if t is None else t for t in smallest]
    share = math.inf
    if cands:
        rates = [t / (SMALLEST_PIXELS * PROBE_SAMPLES) for t in smallest]
        share = vm.trial_share * budget_seconds_at(float(np.median(rates))) / len(cands)
    scale = vm.pilot_spp / PROBE_SAMPLES
    skipped = [smallest[i] * scale > share for i in range(len(cands))]
    for i, o in enumerate(cands):
        if not skipped[i]:
            render_chunk(i, _probe_pixels(o, scene, len(order)))

    def rate(i):
        js = jobs[i]
        n = sum(j.rendered() for j in js)
        return sum(j.tally.seconds for j in js) / max(n, 1)

    for k in range(TRIAL_ROUNDS):
        for i in range(len(cands)):
            if skipped[i]:
                continue
            spent = sum(j.tally.seconds for j in jobs[i])
            allowed = rendered[i] + int(max(share - spent, 0.0) / (rate(i) * vm.pilot_spp))
            allowed = min(len(order), allowed)
            end = rendered[i] + -(-(allowed - rendered[i]) // (TRIAL_ROUNDS - k))
            if end > rendered[i]:
                render_chunk(i, end)
    trials, records = [], []
    pooled = _pooled_mean(accs, len(order))
    for o, acc, js, n in zip(cands, accs, jobs, rendered):
        k = sum(j.rendered() for j in js)
        seconds = sum(j.tally.seconds for j in js)
        a = np.full(len(order), np.nan)
        var = acc.mean_and_variance(np.arange(n))[1]
        a[:n] = relative_variance(pooled[:n], var) * vm.pilot_spp
        # The chunks' seconds per sample, the probe's aside (its launch is mostly overhead).
        rates = [j.tally.seconds / j.rendered() for j in js[1:] if j.rendered()]
        spread = float(np.std(np.log(rates))) if len(rates) > 1 else 0.0
        if k:
            per_sample = seconds / k
        else:
            per_sample = smallest[len(trials)] / (SMALLEST_PIXELS * PROBE_SAMPLES)
        t = Trial(o, option_label(o, default), a, per_sample, spread)
        records.append({"label": t.label, **renderers.record(o),
                        "skipped": (f"its smallest trial ({SMALLEST_PIXELS} pixels x "
                                    f"{vm.pilot_spp} samples, {smallest[len(trials)] * scale:.3g}"
                                    f" s at start-up) is over its share"
                                    if skipped[len(trials)] else None),
                        "samples": k, "trial_pixels": n,
                        "kernel_seconds": sum(j.tally.kernel_seconds for j in js),
                        "seconds": seconds,
                        "shadow_rays_traced": sum(j.tally.shadow_rays for j in js),
                        "seconds_per_sample": t.seconds_per_sample,
                        "seconds_spread": spread,
                        "mean_relvar_per_sample": float(np.nanmean(a)) if n else None,
                        "relvar_x_seconds": t.cost()})
        trials.append(t)
    return _TrialRun(cands, raw, order, accs, rendered, trials, records, samples, tseed,
                     share)


def held_out_relvar(mean: np.ndarray, variance: np.ndarray, radius: int,
                    valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """What held-out decisions see of each pixel's per-sample relative variance: its
    neighbours' per-sample variance over its neighbours' mean squared (maps.held_out_mean
    of each channel; relative_variance of the two), the pixel itself left out. `mean` and
    `variance` are (H, W, 3): each pixel's mean and variance of one sample; `valid` (H, W)
    the pixels that count. Also how many pixels each is over (0: none; it is then 0).

    Pooled before the ratio, not a mean of the neighbours' own ratios: with a few samples a
    pixel's own mean rises with the rare bright sample that raises its variance, so its own
    ratio hides how rare and bright the sample was, and pixels whose samples missed it look
    converged (many-1000's enclosed lights)."""
    h, w = mean.shape[:2]
    m = np.empty((h, w, 3))
    v = np.empty((h, w, 3))
    count = None
    for ch in range(3):
        m[..., ch], count = held_out_mean(mean[..., ch], radius, valid)
        v[..., ch], _ = held_out_mean(variance[..., ch], radius, valid)
    return relative_variance(m, v), count


def held_out_pilot(acc: Accumulator, spp: int, radius: int, h: int, w: int) -> np.ndarray:
    """held_out_relvar of a pilot of `spp` samples per pixel, (H, W) (an image of one pixel:
    its own)."""
    mean, var = acc.mean_and_variance()
    m, v = mean.reshape(h, w, 3), (var * spp).reshape(h, w, 3)
    a, count = held_out_relvar(m, v, radius)
    return np.where(count > 0, a, relative_variance(m, v))


def variance_pilot(scene: Scene, plan: Plan, base: RenderOptions, renderers: Renderers,
                   seed: int, pass_size: int | None, progress: bool,
                   clock: Clock | None = None) -> Pilot:
    """The estimator trial (if the map has candidates), then the pilot, then the map."""
    vm = plan.map
    clock = clock or Clock()
    w, h = scene.sensor.width, scene.sensor.height
    num_pixels = w * h
    default = plan.default_options(base)
    explicit = default.with_(estimator=vm.estimator) if vm.estimator is not None else None
    bar = Progress(vm.pilot_spp * num_pixels * 2, unit="pilot samples", enabled=progress)

    def budget_seconds_at(seconds_per_sample):
        if plan.budget_seconds is not None:
            return plan.budget_seconds
        return (plan.budget or vm.pilot_spp) * num_pixels * seconds_per_sample

    with Phase(clock, "trial"):
        trial = _trial(plan, scene, default, renderers, seed, pass_size, bar,
                       budget_seconds_at)
    cands, tpix, samples = trial.candidates, trial.pixels, trial.samples
    choice_record = None
    if explicit is not None:
        popts, chosen_by = explicit, "map.variance.estimator"
    elif any(t.pixels for t in trial.trials):
        # The pilot's estimator: the first candidate within allocation.TOLERANCE of the
        # best score over the whole image (a steady choice).
        everywhere = np.zeros(len(tpix), np.int64)
        fallback = int(np.argmin([t.cost() for t in trial.trials]))
        pick, scores = choose_estimators(trial.trials, everywhere, [0], fallback)
        popts, chosen_by = cands[pick[0]], "trial"
        flip = choice_flip_rate(trial.trials, everywhere, [0], fallback, pick)
        choice_record = {**scores[0], "flip_rate": flip[0]}
    else:
        popts, chosen_by = default.validate(), "default"
    with Phase(clock, "pilot"):
        pilot_acc = Accumulator(num_pixels)
        rest = image_tile_order(w, h)
        kept = 0
        if popts in cands and not vm.held_out:
            # The trial's samples of the pilot's options are the pilot's samples of its
            # trial pixels (same seed, pixels and sample indices): kept, not rendered twice.
            i = cands.index(popts)
            kept = trial.rendered[i]
            acc = trial.accs[i]
            for name in ("sum", "sum_sq", "count"):
                getattr(pilot_acc, name)[tpix[:kept]] = getattr(acc, name)[:kept]
            keep_mask = np.ones(num_pixels, bool)
            keep_mask[tpix[:kept]] = False
            rest = rest[keep_mask[rest]]
        pr = renderers.get(popts)
        pj = Job(-1, pr, rest, vm.pilot_spp, seed, job_pass_size(pr, rest, pass_size))
        k = 0
        if len(rest):
            k = render_jobs([pj], pilot_acc, bar=bar, bar_at=samples).tally.samples
        bar.close()
        samples += k
        if not vm.held_out:
            pilot_acc.nonfinite += sum(a.nonfinite for a in trial.accs)
        if popts in cands and (kept or not k):
            seconds_per_sample = trial.trials[cands.index(popts)].seconds_per_sample
        else:
            seconds_per_sample = pj.tally.seconds / max(k, 1)
    with Phase(clock, "map"):
        relvar_flat = relative_variance(*pilot_acc.mean_and_variance())
        if vm.held_out:
            smoothed = held_out_pilot(pilot_acc, vm.pilot_spp, max(vm.smooth, 1), h, w)
        else:
            smoothed = box_filter(relvar_flat.reshape(h, w), vm.smooth)
        cuts = np.quantile(smoothed, list(vm.quantiles))
        # maps.variance_map's ids (held-out: of the causal mean), its smoothing and
        # quantiles computed once for map and record
        region_map = np.searchsorted(cuts, smoothed, side="left").astype(
            id_dtype(len(cuts)))
    records = trial.records
    record = {"estimator": popts.estimator, "options": option_label(popts, default),
              "chosen_by": chosen_by, "spp": vm.pilot_spp, "samples": samples,
              "decisions": vm.decisions,
              "kernel_seconds": pj.tally.kernel_seconds + sum(t["kernel_seconds"]
                                                              for t in records),
              "seconds": pj.tally.seconds + sum(t["seconds"] for t in records),
              "shadow_rays_traced": pj.tally.shadow_rays + sum(t["shadow_rays_traced"]
                                                               for t in records),
              "quantiles": list(vm.quantiles), "smooth": vm.smooth,
              "thresholds": [float(t) for t in cuts],
              "trial_pixels": int(len(tpix)), "trial_stride": vm.trial_stride,
              "trial_seed": trial.seed, "trial_share": vm.trial_share,
              "trial_seconds": sum(t["seconds"] for t in records),
              "trial_samples": trial.samples,
              "trial_share_seconds_per_candidate": (trial.share_seconds
                                                    if math.isfinite(trial.share_seconds)
                                                    else None),
              "trial": records}
    if choice_record is not None:
        record["choice"] = choice_record
    return Pilot(popts.validate(), pilot_acc, vm.pilot_spp, relvar_flat * vm.pilot_spp,
                 region_map, seconds_per_sample, trial.trials, trial.raw, tpix, samples,
                 record, vm.held_out)
