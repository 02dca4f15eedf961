"""A variance map's trial and pilot: before the regions are rendered, each estimator
candidate renders a few samples of a grid of trial pixels (the trial), then the pilot's
options render a few samples of every pixel (the pilot), whose relative variance, smoothed
and cut at quantiles, is the region map. The regions that render as the pilot keep its
samples; manylights.selective.budget decides the rest from what is measured here."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manylights.renderer.accumulate import Accumulator
from manylights.renderer.options import RenderOptions
from manylights.renderer.progress import Progress
from manylights.scene.model import Scene
from manylights.selective.allocation import (Trial, image_tile_order, option_label, tile_order,
                                             trial_pixels)
from manylights.selective.jobs import Job, Renderers, job_pass_size, render_jobs
from manylights.selective.maps import box_filter, id_dtype, relative_variance
from manylights.selective.plan import Plan

# An estimator trial runs in this many rounds (see variance_pilot).
TRIAL_ROUNDS = 2


@dataclass
class Pilot:
    """What a variance map's pilot (and its estimator trial) leaves for the plan."""
    options: RenderOptions
    acc: Accumulator                 # the pilot's samples 0 .. spp - 1 of every pixel
    spp: int
    per_sample_relvar: np.ndarray    # (pixels,) the pilot's a_i
    region_map: np.ndarray
    seconds_per_sample: float        # the pilot's options' device seconds per sample
    trials: list[Trial]
    trial_raw: list[dict]            # each trial's candidate as the plan gives it
    trial_pixels: np.ndarray
    samples: int                     # samples rendered, trial included
    record: dict

    def trial_of(self, options: RenderOptions) -> int | None:
        """The index of the trial of `options`, None if no candidate has them."""
        return next((i for i, t in enumerate(self.trials) if t.options == options), None)


@dataclass
class RegionStatistics:
    """A region's mean per-sample relative variance and device seconds per sample."""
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
    where = np.isin(pilot.trial_pixels, pixels)
    a = t.per_sample_relvar[where] if where.any() else t.per_sample_relvar
    return RegionStatistics(float(a.mean()), t.seconds_per_sample)


@dataclass
class _TrialRun:
    candidates: list[RenderOptions]
    raw: list[dict]                  # each candidate as the plan gives it
    pixels: np.ndarray               # the trial pixels, in tile order
    accs: list[Accumulator]          # each candidate's samples of the trial pixels
    trials: list[Trial]
    records: list[dict]
    samples: int


def _trial(plan: Plan, default: RenderOptions, renderers: Renderers, seed: int,
           pass_size: int | None, w: int, h: int, bar: Progress) -> _TrialRun:
    vm = plan.map
    pairs = vm.candidates(default)
    raw, cands = [c for c, _ in pairs], [o for _, o in pairs]
    tpix = tile_order(trial_pixels(w, h, vm.trial_stride), w) if cands else \
        np.zeros(0, np.uint32)
    samples = 0
    # The candidates take turns over TRIAL_ROUNDS slices of the trial pixels, so that other
    # work on the device slows them alike rather than whichever ran at the time.
    accs = [Accumulator(len(tpix)) for _ in cands]
    jobs = [[] for _ in cands]
    for chunk in np.array_split(np.arange(len(tpix)), min(TRIAL_ROUNDS, max(len(tpix), 1))):
        for i, o in enumerate(cands):
            r = renderers.get(o)
            job = Job(-1, r, tpix[chunk], vm.pilot_spp, seed,
                      job_pass_size(r, chunk, pass_size), slots=chunk)
            samples += render_jobs([job], accs[i], bar=bar, bar_at=samples).tally.samples
            jobs[i].append(job)
    trials, records = [], []
    for o, acc, js in zip(cands, accs, jobs):
        k = vm.pilot_spp * len(tpix)
        kernel = sum(j.tally.kernel_seconds for j in js)
        t = Trial(o, option_label(o, default),
                  relative_variance(*acc.mean_and_variance()) * vm.pilot_spp,
                  kernel / max(k, 1))
        trials.append(t)
        records.append({"label": t.label, **renderers.record(o),
                        "samples": k, "kernel_seconds": kernel,
                        "seconds": sum(j.tally.seconds for j in js),
                        "shadow_rays_traced": sum(j.tally.shadow_rays for j in js),
                        "seconds_per_sample": t.seconds_per_sample,
                        "mean_relvar_per_sample": float(t.per_sample_relvar.mean()),
                        "relvar_x_seconds": t.cost()})
    return _TrialRun(cands, raw, tpix, accs, trials, records, samples)


def variance_pilot(scene: Scene, plan: Plan, base: RenderOptions, renderers: Renderers,
                   seed: int, pass_size: int | None, progress: bool) -> Pilot:
    """The estimator trial (if the map has candidates), then the pilot, then the map."""
    vm = plan.map
    w, h = scene.sensor.width, scene.sensor.height
    num_pixels = w * h
    default = plan.default_options(base)
    n_cands = len(vm.candidates(default))
    n_trial = len(trial_pixels(w, h, vm.trial_stride)) if n_cands else 0
    explicit = default.with_(estimator=vm.estimator) if vm.estimator is not None else None
    # The pilot's options render the trial pixels once if they are a candidate's (below).
    shared = bool(n_cands) and (explicit is None or explicit in vm.candidate_options(default))
    bar = Progress(vm.pilot_spp * (num_pixels + n_trial * (n_cands - shared)),
                   unit="pilot samples", enabled=progress)
    trial = _trial(plan, default, renderers, seed, pass_size, w, h, bar)
    cands, tpix, samples = trial.candidates, trial.pixels, trial.samples
    if explicit is not None:
        popts, chosen_by = explicit, "map.variance.estimator"
    elif trial.trials:
        popts = trial.trials[int(np.argmin([t.cost() for t in trial.trials]))].options
        chosen_by = "trial"
    else:
        popts, chosen_by = default.validate(), "default"
    pilot_acc = Accumulator(num_pixels)
    rest = image_tile_order(w, h)
    if popts in cands:
        # The trial's samples of the pilot's options are the pilot's samples of the trial
        # pixels (same seed, pixels and sample indices): kept, not rendered twice.
        acc = trial.accs[cands.index(popts)]
        for name in ("sum", "sum_sq", "count"):
            getattr(pilot_acc, name)[tpix] = getattr(acc, name)
        keep = np.ones(num_pixels, bool)
        keep[tpix] = False
        rest = rest[keep[rest]]
    pr = renderers.get(popts)
    pj = Job(-1, pr, rest, vm.pilot_spp, seed, job_pass_size(pr, rest, pass_size))
    k = 0
    if len(rest):
        k = render_jobs([pj], pilot_acc, bar=bar, bar_at=samples).tally.samples
    bar.close()
    samples += k
    pilot_acc.nonfinite += sum(a.nonfinite for a in trial.accs)
    if popts in cands:
        seconds_per_sample = trial.trials[cands.index(popts)].seconds_per_sample
    else:
        seconds_per_sample = pj.tally.kernel_seconds / max(k, 1)
    relvar_flat = relative_variance(*pilot_acc.mean_and_variance())
    smoothed = box_filter(relvar_flat.reshape(h, w), vm.smooth)
    cuts = np.quantile(smoothed, list(vm.quantiles))
    # maps.variance_map's ids, its smoothing and quantiles computed once for map and record
    region_map = np.searchsorted(cuts, smoothed, side="left").astype(id_dtype(len(cuts)))
    records = trial.records
    record = {"estimator": popts.estimator, "options": option_label(popts, default),
              "chosen_by": chosen_by, "spp": vm.pilot_spp, "samples": samples,
              "kernel_seconds": pj.tally.kernel_seconds + sum(t["kernel_seconds"]
                                                              for t in records),
              "seconds": pj.tally.seconds + sum(t["seconds"] for t in records),
              "shadow_rays_traced": pj.tally.shadow_rays + sum(t["shadow_rays_traced"]
                                                               for t in records),
              "quantiles": list(vm.quantiles), "smooth": vm.smooth,
              "thresholds": [float(t) for t in cuts],
              "trial_pixels": int(len(tpix)), "trial_stride": vm.trial_stride,
              "trial": records}
    return Pilot(popts.validate(), pilot_acc, vm.pilot_spp, relvar_flat * vm.pilot_spp,
                 region_map, seconds_per_sample, trial.trials, trial.raw, tpix, samples, record)
