"""Selective rendering: the regions of one image rendered with their own estimator, options
and budget, and adaptive sampling that spends samples where the estimated error is.

Pixels are grouped by region before launch: each region's pixel list is one `run_pass`
call of one Renderer, so a work-group runs one estimator, and regions with the same
RenderOptions share that Renderer (one program per distinct options, built once and cached:
a new map never recompiles). All Renderers share one DeviceScene. Passes are interleaved
across regions, the least advanced region first, so the progress bar moves evenly.

A pixel's samples depend only on (seed, pixel, sample index) and are merged in sample
order, so every rendered pixel of a selective or adaptive render is bit for bit the same
pixel of a full render with its region's options, seed (+ the region's seed offset) and
final sample count.
"""

from __future__ import annotations

import math
import os
import platform
import time
from dataclasses import dataclass, field, replace

import numpy as np

from manylights import __version__
from manylights.renderer.accumulate import Accumulator
from manylights.errors import ManylightsError
from manylights.renderer.program import render_program_spec, resolve_integrator
from manylights.renderer.options import RenderOptions
from manylights.renderer.progress import Progress
from manylights.selective.allocation import (Trial, allocate, allocate_levels, choose_estimators,
                         image_tile_order, option_label, tile_order, trial_pixels)
from manylights.selective.plan import (AUTO, OPTION_KEYS, MaskMap, Plan, ShapesMap, VarianceMap, box_filter, id_dtype,
                      load_plan, max_filter, relative_variance)
from manylights.renderer.passes import DeviceScene, DeviceSums, Renderer, pass_counts
from manylights.renderer.loop import RenderResult
from manylights.scene.model import Scene


@dataclass
class SelectiveResult(RenderResult):
    region: np.ndarray | None = None               # (H, W) region ids
    regions: list[dict] = field(default_factory=list)  # one record per region, by id


class _Renderers:
    """One Renderer per distinct RenderOptions, all on one DeviceScene; and the record of
    each options' program (computed once: it reads every kernel source)."""

    def __init__(self, scene: Scene, device_scene: DeviceScene):
        self.scene, self.ds = scene, device_scene
        self.by_options: dict[RenderOptions, Renderer] = {}
        self._records: dict[RenderOptions, dict] = {}

    def get(self, options: RenderOptions) -> Renderer:
        r = self.by_options.get(options)
        if r is None:
            r = self.by_options[options] = self.ds.renderer(options)
        return r

    def record(self, options: RenderOptions) -> dict:
        if options not in self._records:
            r = self.by_options.get(options)
            self._records[options] = _options_record(self.scene, options,
                                                     r.spec if r is not None else None)
        return dict(self._records[options])


@dataclass
class _Job:
    """A region being rendered: samples done .. spp - 1 of its pixels remain."""
    rid: int
    renderer: Renderer
    pixels: np.ndarray
    spp: int
    seed: int
    pass_size: int
    done: int = 0
    # Samples the pixels had when the job was made (kept from the pilot or an earlier round).
    start: int = 0
    # Where the pixels' samples go in the accumulator (None: at the pixel indices).
    slots: np.ndarray | None = None
    # Per pixel (first sample, end): pixels whose counts differ in one job, `done` and `spp`
    # then counting from each pixel's first sample (Renderer.run_pass's ranges).
    ranges: np.ndarray | None = None
    passes: int = 0
    kernel_seconds: float = 0.0
    seconds: float = 0.0
    shadow_rays: int = 0

    def pass_samples(self, count: int) -> int:
        """Samples a pass of `count` from `done` renders."""
        if self.ranges is None:
            return count * len(self.pixels)
        return int(pass_counts(self.ranges, self.done, count).sum())

    def rendered(self) -> int:
        """Samples rendered by the job so far (kept ones not counted)."""
        if self.ranges is None:
            return (self.done - self.start) * len(self.pixels)
        return int(pass_counts(self.ranges, 0, self.done).sum())


def _as_options(options: RenderOptions | str | None) -> RenderOptions:
    if isinstance(options, str):
        options = RenderOptions(estimator=options)
    return (options or RenderOptions()).validate()


def _device_scene(scene: Scene, device, device_scene) -> DeviceScene:
    if device_scene is None:
        return DeviceScene(scene, device)
    if device_scene.scene is not scene:
        raise ManylightsError("device_scene holds another scene")
    return device_scene


def _run(job: _Job, count: int, local: Accumulator, sums: DeviceSums | None,
         by_item: bool) -> int:
    """One pass of `job`: through `sums`, a copy of accumulators on the device (indexed by
    place in the job's pixel list with `by_item`, else by pixel), where the device has
    doubles, else into `local` on the host (its own accumulators, in its pixels' order)."""
    t0 = time.perf_counter()
    rendered = job.pass_samples(count)
    if sums is not None:
        res = job.renderer.run_pass_sums(sums, job.seed, job.done, count, job.pixels,
                                         by_item=by_item, ranges=job.ranges)
    else:
        res = job.renderer.run_pass(job.seed, job.done, count, job.pixels, ranges=job.ranges)
        local.add(res.samples, counts=None if job.ranges is None else
                  pass_counts(job.ranges, job.done, count))
    job.seconds += time.perf_counter() - t0
    job.kernel_seconds += res.kernel_seconds
    job.shadow_rays += res.shadow_rays
    job.done += count
    job.passes += 1
    return rendered


_FIELDS = ("sum", "sum_sq", "count")


def _next_job(jobs) -> int | None:
    """The least advanced unfinished job (by share of its samples, then region id)."""
    live = [k for k, j in enumerate(jobs) if j.done < j.spp]
    return min(live, key=lambda k: (jobs[k].done / jobs[k].spp, jobs[k].rid)) if live else None


def _render_jobs(jobs, acc: Accumulator, bar: Progress, wall0: float,
                 should_stop, bar_offset: int = 0) -> tuple[bool, int]:
    """Interleave the jobs' passes, the least advanced first; (partial?, samples done).
    The bar shows bar_offset + the samples done here.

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
        index = None
        local = [acc] * len(jobs)
        device_sums = [DeviceSums(jobs[0].renderer, acc)] * len(jobs)
    else:
        index = [j.pixels if j.slots is None else j.slots for j in jobs]
        local = []
        for i in index:
            a = Accumulator(len(i))
            for name in _FIELDS:
                getattr(a, name)[:] = getattr(acc, name)[i]
            local.append(a)
        device_sums = [DeviceSums(j.renderer, a) if j.renderer.sums_kernel is not None
                       else None for j, a in zip(jobs, local)]
    done_samples = 0
    partial = False
    while (k := _next_job(jobs)) is not None:
        j = jobs[k]
        done_samples += _run(j, min(j.pass_size, j.spp - j.done), local[k], device_sums[k],
                             by_item=not shared)
        shown = bar_offset + done_samples
        bar.update(shown, shown / max(time.perf_counter() - wall0, 1e-9))
        if should_stop is not None and should_stop() and any(x.done < x.spp for x in jobs):
            partial = True
            break
    for d in device_sums[:1] if shared else device_sums:
        if d is not None:
            d.read_back()
    if not shared:
        for i, a in zip(index, local):
            for name in _FIELDS:
                getattr(acc, name)[i] = getattr(a, name)
            acc.nonfinite += a.nonfinite
    return partial, done_samples


def _group(region_map: np.ndarray) -> dict[int, np.ndarray]:
    """Each id's pixel indices (uint32) in tile order (allocation.tile_order: a work-group
    covers a compact patch of the region), by one stable sort on (id, Morton code)."""
    h, w = region_map.shape
    order = image_tile_order(w, h)
    flat = region_map.ravel()[order]
    order = order[np.argsort(flat, kind="stable")]
    ids, starts = np.unique(region_map.ravel()[order], return_index=True)
    ends = list(starts[1:]) + [len(order)]
    return {int(i): np.ascontiguousarray(order[s:e]) for i, s, e in zip(ids, starts, ends)}


def _options_record(scene: Scene, o: RenderOptions, spec=None) -> dict:
    spec = spec or render_program_spec(scene, o)
    integrator, depth = resolve_integrator(scene, o)
    return {"estimator": o.estimator, "integrator": integrator,
            "max_depth": depth if integrator == "path" else None,
            "mis": spec.has("MIS"), "shadow_rays": o.shadow_rays,
            "candidates": o.candidates if o.estimator == "ris" else None,
            "ris_source": o.ris_source if o.estimator == "ris" else None,
            "defines": " ".join(spec.options), "kernel_cache_key": spec.cache_key()}


def _metadata(scene: Scene, ds: DeviceScene, renderers: list[Renderer], records: list[dict],
              acc: Accumulator, seed: int, wall: float, partial: bool, **extra) -> dict:
    rendered = [r for r in records if r["kind"] == "render" and r["pixels"]]
    kernel = sum(r["kernel_seconds"] for r in records)
    rays = sum(r["shadow_rays_traced"] for r in records)
    samples = int(acc.count.sum())
    counts = acc.count
    h, w = scene.sensor.height, scene.sensor.width
    return {
        "scene": scene.path or "<memory>",
        "estimator": "+".join(sorted({r["estimator"] for r in rendered})) or "none",
        "integrator": "+".join(sorted({r["integrator"] for r in rendered})) or "none",
        "spp": int(counts.max()) if counts.size else 0,
        "spp_requested": max([r["spp_requested"] for r in rendered], default=0),
        "mean_spp": samples / max(counts.size, 1),
        "seed": seed,
        "partial": partial,
        "seconds": wall,
        "wall_seconds": wall,
        "kernel_seconds": kernel,
        "compile_seconds": sum(r.compile_seconds for r in renderers),
        "bvh_seconds": ds.bvh_seconds,
        "samples": samples,
        "samples_per_second": samples / wall if wall > 0 else 0.0,
        "shadow_rays": rays,
        "shadow_rays_per_second": rays / wall if wall > 0 else 0.0,
        "nonfinite_samples": acc.nonfinite,
        "device": str(ds.device_info),
        "device_version": ds.device_info.version,
        "defines": " | ".join(" ".join(r.spec.options) for r in renderers),
        "kernel_cache_key": ",".join(r.spec.cache_key() for r in renderers),
        "programs": len(renderers),
        "num_lights": len(scene.lights),
        "num_triangles": scene.num_triangles,
        "width": w,
        "height": h,
        "version": __version__,
        "host": platform.node(),
        "regions": records,
        **extra,
    }


# An estimator trial runs in this many rounds (see _variance_pilot).
TRIAL_ROUNDS = 2


@dataclass
class _Pilot:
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


def _variance_pilot(scene: Scene, plan: Plan, base: RenderOptions, renderers: _Renderers,
                    seed: int, pass_size: int | None, progress: bool, wall0: float) -> _Pilot:
    """The estimator trial (if the map has candidates), then the pilot, then the map."""
    vm = plan.map
    w, h = scene.sensor.width, scene.sensor.height
    num_pixels = w * h
    default = plan.default_options(base)
    pairs = vm.candidates(default)
    raw, cands = [c for c, _ in pairs], [o for _, o in pairs]
    tpix = tile_order(trial_pixels(w, h, vm.trial_stride), w) if cands else \
        np.zeros(0, np.uint32)
    explicit = default.with_(estimator=vm.estimator) if vm.estimator is not None else None
    shared = bool(cands) and (explicit is None or explicit in cands)   # see below
    bar = Progress(vm.pilot_spp * (num_pixels + len(tpix) * (len(cands) - shared)),
                   unit="pilot samples", enabled=progress)
    samples = 0
    # The candidates take turns over TRIAL_ROUNDS slices of the trial pixels, so that other
    # work on the device slows them alike rather than whichever ran at the time.
    trial_accs = [Accumulator(len(tpix)) for _ in cands]
    trial_jobs = [[] for _ in cands]
    for chunk in np.array_split(np.arange(len(tpix)), min(TRIAL_ROUNDS, max(len(tpix), 1))):
        for i, o in enumerate(cands):
            r = renderers.get(o)
            job = _Job(-1, r, tpix[chunk], vm.pilot_spp, seed,
                       pass_size or r.default_pass_size(len(chunk)), slots=chunk)
            _, k = _render_jobs([job], trial_accs[i], bar, wall0, None, samples)
            samples += k
            trial_jobs[i].append(job)
    nonfinite = sum(a.nonfinite for a in trial_accs)
    trials, trial_records = [], []
    for o, acc, js in zip(cands, trial_accs, trial_jobs):
        k = vm.pilot_spp * len(tpix)
        kernel = sum(j.kernel_seconds for j in js)
        t = Trial(o, option_label(o, default),
                  relative_variance(*acc.mean_and_variance()) * vm.pilot_spp,
                  kernel / max(k, 1))
        trials.append(t)
        trial_records.append({"label": t.label, **renderers.record(o),
                              "samples": k, "kernel_seconds": kernel,
                              "seconds": sum(j.seconds for j in js),
                              "shadow_rays_traced": sum(j.shadow_rays for j in js),
                              "seconds_per_sample": t.seconds_per_sample,
                              "mean_relvar_per_sample": float(t.per_sample_relvar.mean()),
                              "relvar_x_seconds": t.cost()})
    if explicit is not None:
        popts, chosen_by = explicit, "map.variance.estimator"
    elif trials:
        popts, chosen_by = trials[int(np.argmin([t.cost() for t in trials]))].options, "trial"
    else:
        popts, chosen_by = default.validate(), "default"
    pilot_acc = Accumulator(num_pixels)
    rest = image_tile_order(w, h)
    if popts in cands:
        # The trial's samples of the pilot's options are the pilot's samples of the trial
        # pixels (same seed, pixels and sample indices): kept, not rendered twice.
        acc = trial_accs[cands.index(popts)]
        for name in ("sum", "sum_sq", "count"):
            getattr(pilot_acc, name)[tpix] = getattr(acc, name)
        keep = np.ones(num_pixels, bool)
        keep[tpix] = False
        rest = rest[keep[rest]]
    pr = renderers.get(popts)
    pj = _Job(-1, pr, rest, vm.pilot_spp, seed, pass_size or pr.default_pass_size(len(rest)))
    k = 0
    if len(rest):
        _, k = _render_jobs([pj], pilot_acc, bar, wall0, None, samples)
    bar.close()
    samples += k
    pilot_acc.nonfinite += nonfinite
    if popts in cands:
        seconds_per_sample = trials[cands.index(popts)].seconds_per_sample
    else:
        seconds_per_sample = pj.kernel_seconds / max(k, 1)
    relvar_flat = relative_variance(*pilot_acc.mean_and_variance())
    relvar = relvar_flat.reshape(h, w)
    smoothed = box_filter(relvar, vm.smooth)
    cuts = np.quantile(smoothed, list(vm.quantiles))
    # variance_map, its smoothing and quantiles computed once for the map and the record
    region_map = np.searchsorted(cuts, smoothed, side="left").astype(id_dtype(len(cuts)))
    trial_kernel = sum(t["kernel_seconds"] for t in trial_records)
    record = {"estimator": popts.estimator, "options": option_label(popts, default),
              "chosen_by": chosen_by, "spp": vm.pilot_spp, "samples": samples,
              "kernel_seconds": pj.kernel_seconds + trial_kernel,
              "seconds": pj.seconds + sum(t["seconds"] for t in trial_records),
              "shadow_rays_traced": pj.shadow_rays + sum(t["shadow_rays_traced"]
                                                         for t in trial_records),
              "quantiles": list(vm.quantiles), "smooth": vm.smooth,
              "thresholds": [float(t) for t in cuts],
              "trial_pixels": int(len(tpix)), "trial_stride": vm.trial_stride,
              "trial": trial_records}
    return _Pilot(popts.validate(), pilot_acc, vm.pilot_spp, relvar_flat * vm.pilot_spp,
                  region_map, seconds_per_sample, trials, raw, tpix, samples, record)


def _choose_auto_estimators(plan: Plan, pilot: _Pilot, opts: dict,
                            spp_of: dict) -> dict[int, dict]:
    """Set opts[rid] for the regions whose estimator is "auto" (holding the pilot's options
    now, with spp_of[rid] samples); the choice records. A region that keeps the pilot's n0
    samples of n needs n - n0 new ones: another candidate is taken only if its score (relative
    variance x cost) is below the pilot's times (n - n0) / n, i.e. only if in the time of those
    n - n0 samples it reaches a lower variance than the n samples would."""
    auto = [rid for rid, r in plan.regions.items() if not r.constant and r.estimator == AUTO]
    if not auto:
        return {}
    cands = [t.options for t in pilot.trials]
    keep = cands.index(pilot.options) if pilot.options in cands else None
    fallback = keep if keep is not None else int(np.argmin([t.cost() for t in pilot.trials]))
    discount = {}
    for rid in auto:
        n = spp_of[rid]
        kept = pilot.spp if (plan.regions[rid].seed_offset == 0 and n >= pilot.spp) else 0
        discount[rid] = (n - kept) / n
    trial_region = pilot.region_map.ravel()[pilot.trial_pixels]
    choice, scores = choose_estimators(pilot.trials, trial_region, auto, fallback, keep, discount)
    for rid in auto:
        i = choice[rid]
        opts[rid] = _auto_options(plan.regions[rid], cands[i], pilot.trial_raw[i])
        scores[rid]["chosen"] = pilot.trials[i].label
    return scores


def _auto_options(region, candidate: RenderOptions, raw: dict) -> RenderOptions:
    """An auto region's options: the candidate's, with the keys the region sets that the
    candidate does not (the region's keys include the plan's defaults, on which the
    candidates were built, so only the region's own keys change anything)."""
    own = {k: getattr(region, k) for k in OPTION_KEYS
           if k != "estimator" and k not in raw and getattr(region, k) is not None}
    return replace(candidate, **own).validate()


def _region_statistics(rid: int, o: RenderOptions, pixels: np.ndarray,
                       pilot: _Pilot) -> tuple[float, float]:
    """A region's mean per-sample relative variance and seconds per sample with options o,
    from the pilot (o are the pilot's options: every pixel of the region) or the trial (o
    are a candidate's: the region's trial pixels, else all trial pixels); options neither
    measured are taken to behave as the pilot's."""
    cands = [t.options for t in pilot.trials]
    if o == pilot.options or o not in cands:
        return float(pilot.per_sample_relvar[pixels].mean()), pilot.seconds_per_sample
    t = pilot.trials[cands.index(o)]
    where = np.isin(pilot.trial_pixels, pixels)
    a = t.per_sample_relvar[where] if where.any() else t.per_sample_relvar
    return float(a.mean()), t.seconds_per_sample


def _budget(plan: Plan, opts: dict, groups: dict, pilot: _Pilot | None, default_spp: int,
            done_samples: int, num_pixels: int, share: float = 1.0):
    """Per rendered region: spp, the pilot samples it keeps, its least spp; the statistics
    that shared out the budget among the "auto" spp regions; a note if it did not fit.
    `share`: the part of the samples left after the pilot and the fixed-spp regions that the
    "auto" regions spend now (the first of several rounds: VarianceMap.rounds)."""
    spp_of, reused, floors = {}, {}, {}
    for rid, r in plan.regions.items():
        if r.constant:
            continue
        # The pilot's samples are this region's first samples if it renders as the pilot.
        reuse = (pilot is not None and opts.get(rid) == pilot.options and r.seed_offset == 0)
        n = default_spp if r.spp is None else r.spp
        if n != "auto":
            reuse = reuse and n >= pilot.spp
        floors[rid] = pilot.spp if reuse else 1
        if n == "auto" and pilot is not None:
            # The defensive share: no auto region below floor_share of the budget.
            floors[rid] = max(floors[rid], math.ceil(plan.map.floor_share * plan.budget))
        reused[rid] = pilot.spp if reuse else 0
        spp_of[rid] = n
    note, stats = None, {}
    auto = [rid for rid, n in spp_of.items() if n == "auto" and rid in groups]
    if auto:
        fixed = done_samples + sum(len(groups.get(rid, ())) * (n - reused[rid])
                                   for rid, n in spp_of.items() if n != "auto")
        stats = {rid: _region_statistics(rid, opts[rid], groups[rid], pilot) for rid in auto}
        n_auto, fits = allocate({rid: len(groups[rid]) for rid in auto},
                                {rid: a for rid, (a, _) in stats.items()},
                                {rid: c for rid, (_, c) in stats.items()},
                                floors, reused, (plan.budget * num_pixels - fixed) * share)
        if not fits:
            note = f"budget {plan.budget} is below what the pilot and the fixed regions take"
        spp_of.update(n_auto)
    for rid, n in spp_of.items():   # regions with no pixels
        if n == "auto":
            spp_of[rid] = floors[rid]
    return spp_of, reused, floors, stats, note


def render_selective(scene: Scene, plan: Plan | str | os.PathLike, seed: int = 0,
                     device: str | None = None, progress: bool = False, should_stop=None, *,
                     spp: int | None = None, options: RenderOptions | str | None = None,
                     pass_size: int | None = None,
                     device_scene: DeviceScene | None = None) -> SelectiveResult:
    """Render `plan` (a Plan or a plan file). Regions inherit `options` (default
    RenderOptions()) and `spp` (default: the scene's) for what they leave unset.
    `should_stop()` is asked after every pass; yes ends the render there, marked partial."""
    wall0 = time.perf_counter()
    if not isinstance(plan, Plan):
        plan = load_plan(plan)
    base = _as_options(options)
    default_spp = scene.sensor.spp if spp is None else int(spp)
    if default_spp < 1:
        raise ManylightsError(f"spp must be at least 1 (got {default_spp})")
    w, h = scene.sensor.width, scene.sensor.height
    num_pixels = w * h
    # Everything that can be checked without rendering is checked before the first pass.
    if not isinstance(plan.map, VarianceMap):
        region_map = plan.region_map(w, h)
    opts = {rid: r.options(base) for rid, r in plan.regions.items()
            if not r.constant and r.estimator != AUTO}
    ds = _device_scene(scene, device, device_scene)
    renderers = _Renderers(scene, ds)
    acc = Accumulator(num_pixels)
    pilot = None
    done_samples = 0
    if isinstance(plan.map, VarianceMap):
        pilot = _variance_pilot(scene, plan, base, renderers, seed, pass_size, progress, wall0)
        region_map, done_samples = pilot.region_map, pilot.samples
    groups = _group(region_map)
    if pilot is not None:
        # Auto estimators: first every auto region with the pilot's options (whose samples
        # it would keep), to know each region's spp; then a region switches to another
        # candidate only where that is better for the time the region would have spent.
        auto_est = [rid for rid, r in plan.regions.items()
                    if not r.constant and r.estimator == AUTO]
        praw = (pilot.trial_raw[[t.options for t in pilot.trials].index(pilot.options)]
                if pilot.options in [t.options for t in pilot.trials]
                else {"estimator": pilot.options.estimator})
        for rid in auto_est:
            opts[rid] = _auto_options(plan.regions[rid], pilot.options, praw)
        spp_of, reused, floors, stats, note = _budget(plan, opts, groups, pilot, default_spp,
                                                      done_samples, num_pixels)
        choices = _choose_auto_estimators(plan, pilot, opts, spp_of)
        spp_of, reused, floors, stats, note = _budget(plan, opts, groups, pilot, default_spp,
                                                      done_samples, num_pixels)
        rounds = plan.map.rounds
        if rounds > 1:
            # The first round spends its share; the rest is spent by _refine.
            spp_of, reused, floors, stats, _ = _budget(plan, opts, groups, pilot, default_spp,
                                                       done_samples, num_pixels, 1.0 / rounds)
        for rid, st in stats.items():
            choices.setdefault(rid, {}).update(relvar_per_sample=st[0],
                                               seconds_per_sample=st[1])
    else:
        spp_of, reused, floors, _, note = _budget(plan, opts, groups, None, default_spp, 0,
                                                  num_pixels)
        choices = {}

    jobs, records = [], []
    for rid in sorted(plan.regions):
        r = plan.regions[rid]
        pixels = groups.get(rid, np.zeros(0, np.uint32))
        rec = {"id": rid, "name": r.name, "pixels": int(len(pixels)),
               "kind": "constant" if r.constant else "render"}
        if r.constant:
            rec.update(color=[float(c) for c in r.color], spp=0, spp_requested=0, samples=0,
                       kernel_seconds=0.0, seconds=0.0, shadow_rays_traced=0, passes=0)
            records.append(rec)
            continue
        if rid not in opts:     # an auto estimator in a region the map does not use
            opts[rid] = pilot.options if pilot else base
        rec.update(renderers.record(opts[rid]))
        rec.update(spp_requested=int(spp_of[rid]), seed=(seed + r.seed_offset) % 2**32,
                   reused_pilot_spp=0)
        if rid in choices:
            rec["allocation"] = choices[rid]
        records.append(rec)
        if not len(pixels):
            continue   # no program is built for a region the map does not use
        rend = renderers.get(opts[rid])
        job = _Job(rid, rend, pixels, int(spp_of[rid]), rec["seed"],
                   pass_size or rend.default_pass_size(len(pixels)))
        if reused[rid]:
            job.done = job.start = rec["reused_pilot_spp"] = reused[rid]
        jobs.append(job)
    keep = [j.pixels for j in jobs if j.start]
    if keep:
        # The regions that continue from the pilot take its sums (in one copy when all do).
        index = None if sum(map(len, keep)) == num_pixels else np.concatenate(keep)
        for name in ("sum", "sum_sq", "count"):
            if index is None:
                getattr(acc, name)[:] = getattr(pilot.acc, name)
            else:
                getattr(acc, name)[index] = getattr(pilot.acc, name)[index]
    if pilot is not None:
        acc.nonfinite += pilot.acc.nonfinite

    total = sum((j.spp - j.done) * len(j.pixels) for j in jobs)
    refine = pilot is not None and plan.map.rounds > 1 and bool(stats)
    later = 0
    if refine:
        # What the later rounds may spend: the budget less what is spent or planned now.
        later = max(0, int(plan.budget * num_pixels) - done_samples
                    - sum((j.spp - j.start) * len(j.pixels) for j in jobs))
    bar = Progress(total + later, unit="samples", enabled=progress)
    bar0 = time.perf_counter()
    partial, done = _render_jobs(jobs, acc, bar, bar0, should_stop)
    refinement = []
    if refine and not partial:
        partial, refinement = _refine(plan, jobs, acc, stats, groups, w, h,
                                      int(plan.budget * num_pixels), done_samples,
                                      (bar, bar0, done), should_stop, pass_size)
    bar.close()

    mean, var = acc.mean_and_variance()
    by_id = {}
    for j in jobs:
        by_id.setdefault(j.rid, []).append(j)
    for rec in records:
        pixels = groups.get(rec["id"])
        if rec["kind"] == "constant":
            if pixels is not None:
                mean[pixels] = rec["color"]
                var[pixels] = 0.0
            continue
        js = by_id.get(rec["id"], [])
        counts = acc.count[pixels] if js else np.zeros(1, np.int64)
        # spp: the region's first round (every pixel has at least that many samples, unless
        # the render stopped early); the spread after the later rounds beside it.
        rec.update(spp=js[0].done if js else rec["spp_requested"],
                   spp_min=int(counts.min()), spp_max=int(counts.max()),
                   mean_spp=float(counts.mean()),
                   samples=int(counts.sum()) if js else 0,
                   kernel_seconds=sum(j.kernel_seconds for j in js),
                   seconds=sum(j.seconds for j in js),
                   shadow_rays_traced=sum(j.shadow_rays for j in js),
                   passes=sum(j.passes for j in js))
    wall = time.perf_counter() - wall0
    pilot_record = pilot.record if pilot else None
    meta = _metadata(scene, ds, list(renderers.by_options.values()), records, acc, seed, wall,
                     partial, plan=plan.name, map_source=_map_source(plan), pilot=pilot_record,
                     budget=plan.budget, notes=[note] if note else [])
    if pass_size is not None:
        meta["pass_size"] = pass_size
    if refinement:
        meta["refinement"] = refinement
    # Samples rendered, as opposed to kept: the pilot's (and its trial's) once, in full.
    meta["rendered_samples"] = done_samples + sum(j.rendered() for j in jobs)
    if pilot_record is not None:
        # The pilot's cost belongs to the whole image, not to a region.
        meta["kernel_seconds"] += pilot_record["kernel_seconds"]
        meta["shadow_rays"] += pilot_record["shadow_rays_traced"]
        meta["shadow_rays_per_second"] = meta["shadow_rays"] / wall if wall > 0 else 0.0
    return SelectiveResult(mean.reshape(h, w, 3), var.reshape(h, w, 3),
                           acc.count.reshape(h, w), meta, region=region_map, regions=records)


def _refine(plan: Plan, jobs: list, acc: Accumulator, stats: dict, groups: dict, w: int,
            h: int, budget_samples: int, done_samples: int, progress: tuple,
            should_stop, pass_size: int | None) -> tuple[bool, list[dict]]:
    """The rounds after the first of a variance map with rounds > 1 (VarianceMap.rounds):
    each estimates every "auto"-spp pixel's per-sample relative variance a_i again from all
    its samples, cuts the (smoothed) a_i / c_i at the map's quantiles into levels and gives
    the levels' pixels new samples as sqrt(a / c) (allocation.allocate_levels). c_i: seconds
    per sample of the pixel's region, measured on its first round where that rendered enough
    samples, else the trial's. Jobs (appended to `jobs`) continue each pixel from its own
    count, so a pixel is still bit for bit a full render's. (partial?, round records)"""
    vm = plan.map
    bar, bar0, bar_done = progress      # the render's bar, its start, what it shows
    rids = sorted(rid for rid in stats if rid in groups)
    first = {}
    for j in jobs:
        first.setdefault(j.rid, j)
    pixels = np.concatenate([groups[rid] for rid in rids])
    region_of = np.concatenate([np.full(len(groups[rid]), k) for k, rid in enumerate(rids)])
    ends = np.cumsum([len(groups[rid]) for rid in rids])
    spans = [slice(e - len(groups[rid]), e) for rid, e in zip(rids, ends)]   # in `pixels`
    cost = np.empty(len(rids))
    for k, rid in enumerate(rids):
        j = first[rid]
        rendered = j.rendered()
        # A region's own measurement where it is worth one; else the trial's estimate.
        cost[k] = j.kernel_seconds / rendered if rendered >= 4 * len(j.pixels) and \
            j.kernel_seconds > 0 else stats[rid][1]
    inside = np.zeros(h * w, bool)
    inside[pixels] = True
    records, partial = [], False
    for r in range(2, vm.rounds + 1):
        spent = done_samples + sum(j.rendered() for j in jobs)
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
            new.append(_Job(rid, j0.renderer, px, int((want[sel] - have[sel]).max()),
                            j0.seed, pass_size or j0.renderer.default_pass_size(len(px)),
                            ranges=ranges))
        partial, done = _render_jobs(new, acc, bar, bar0, should_stop, bar_offset=bar_done)
        bar_done += done
        jobs.extend(new)
        records.append({"round": r, "samples": int(done), "jobs": len(new),
                        "smooth": vm.refine_smooth, "thresholds": [float(t) for t in cuts],
                        "level_spp": [float(target[level == lv].mean()) if (level == lv).any()
                                      else 0.0 for lv in range(len(vm.quantiles) + 1)],
                        "kernel_seconds": sum(j.kernel_seconds for j in new),
                        "samples_offered": float(left)})
        if partial:
            break
    return partial, records


def _map_source(plan: Plan) -> str:
    m = plan.map
    return {MaskMap: "mask", ShapesMap: "shapes", VarianceMap: "variance"}.get(
        type(m), "array" if m is not None else "none")


def relative_error(mean: np.ndarray, variance: np.ndarray, dilate: int = 1) -> np.ndarray:
    """Adaptive sampling's error estimate, (H, W): the square root of the largest
    `relative_variance` (mean over channels of variance of the mean / (mean^2 + 1e-2)) in
    the (2 dilate + 1)^2 neighbourhood. The neighbourhood keeps a pixel whose few samples
    happen to agree (say, all zero) from stopping while its neighbours are still noisy."""
    return np.sqrt(max_filter(relative_variance(mean, variance), dilate))


def adaptive_levels(pilot_spp: int, max_spp: int, growth: float) -> list[int]:
    levels = [min(pilot_spp, max_spp)]
    while levels[-1] < max_spp:
        levels.append(min(max_spp, max(levels[-1] + 1, int(math.ceil(levels[-1] * growth)))))
    return levels


def render_adaptive(scene: Scene, target: float, options: RenderOptions | str | None = None,
                    seed: int = 0, device: str | None = None, progress: bool = False,
                    should_stop=None, *, pilot_spp: int = 8, max_spp: int | None = None,
                    growth: float = 2.0, dilate: int = 1, pass_size: int | None = None,
                    device_scene: DeviceScene | None = None) -> SelectiveResult:
    """A pilot of `pilot_spp` samples per pixel, then rounds: the pixels whose
    `relative_error` is above `target` get more samples (their count times `growth`, at
    most `max_spp`, default the scene's), the others stop. Region k of the result is the
    pixels that stopped at the k-th sample count (`adaptive_levels`); `samples` holds each
    pixel's count. Each pixel equals the same pixel of a full render with its count."""
    wall0 = time.perf_counter()
    if not (isinstance(target, (int, float)) and math.isfinite(target) and target > 0):
        raise ManylightsError(f"the adaptive target must be a positive relative error (got {target})")
    max_spp = scene.sensor.spp if max_spp is None else int(max_spp)
    if pilot_spp < 2:
        raise ManylightsError(f"the pilot needs at least 2 samples per pixel (got {pilot_spp})")
    if max_spp < pilot_spp:
        raise ManylightsError(f"the maximum spp ({max_spp}) is below the pilot's ({pilot_spp})")
    if not growth > 1:
        raise ManylightsError(f"growth must be above 1 (got {growth})")
    options = _as_options(options)
    ds = _device_scene(scene, device, device_scene)
    rend = _Renderers(scene, ds).get(options)
    w, h = scene.sensor.width, scene.sensor.height
    num_pixels = w * h
    levels = adaptive_levels(pilot_spp, max_spp, growth)
    acc = Accumulator(num_pixels)
    level_of = np.zeros(num_pixels, id_dtype(len(levels) - 1))
    active = rend.all_pixels
    rounds = []
    bar = Progress(max_spp, unit="spp (max)", enabled=progress)
    partial = False
    done = 0
    for li, n in enumerate(levels):
        job = _Job(li, rend, active, n, seed, pass_size or rend.default_pass_size(len(active)),
                   done=done)
        t0 = time.perf_counter()
        stopped, _ = _render_jobs([job], acc, Progress(1, enabled=False), wall0, should_stop)
        level_of[active] = li
        rounds.append({"level": li, "spp_from": done, "spp_to": job.done,
                       "pixels": int(len(active)), "samples": (job.done - done) * len(active),
                       "kernel_seconds": job.kernel_seconds, "seconds": time.perf_counter() - t0,
                       "shadow_rays_traced": job.shadow_rays})
        done = job.done
        bar.update(done, acc.count.sum() / max(time.perf_counter() - wall0, 1e-9))
        if stopped:
            partial = True
            break
        if n == levels[-1]:
            break
        err = relative_error(*(a.reshape(h, w, 3) for a in acc.mean_and_variance()),
                             dilate).ravel()
        active = np.ascontiguousarray(active[err[active] > target])
        if not len(active):
            break
        if should_stop is not None and should_stop():
            partial = True
            break
    bar.close()

    mean, var = (a.reshape(h, w, 3) for a in acc.mean_and_variance())
    err = relative_error(mean, var, dilate)
    region_map = level_of.reshape(h, w)
    opts = _options_record(scene, rend.options, rend.spec)
    records = []
    for li, n in enumerate(levels[:len(rounds)]):
        pixels = int((level_of == li).sum())
        # A round's cost is shared by the pixels it rendered, those that stop later included.
        share = sum(r["kernel_seconds"] * pixels / r["pixels"] for r in rounds[:li + 1])
        wshare = sum(r["seconds"] * pixels / r["pixels"] for r in rounds[:li + 1])
        rays = sum(r["shadow_rays_traced"] * pixels // r["pixels"] for r in rounds[:li + 1])
        records.append({"id": li, "name": f"{n} spp", "kind": "render", "pixels": pixels,
                        **opts, "spp": rounds[li]["spp_to"], "spp_requested": n, "seed": seed,
                        "samples": int(acc.count[level_of == li].sum()),
                        "kernel_seconds": share, "seconds": wshare, "shadow_rays_traced": rays,
                        "passes": None})
    wall = time.perf_counter() - wall0
    meta = _metadata(scene, ds, [rend], records, acc, seed, wall, partial,
                     adaptive={"target": target, "pilot_spp": pilot_spp, "max_spp": max_spp,
                               "growth": growth, "dilate": dilate, "levels": levels,
                               "rounds": rounds,
                               "converged_fraction": float((err <= target).mean())})
    meta["kernel_seconds"] = sum(r["kernel_seconds"] for r in rounds)
    meta["shadow_rays"] = sum(r["shadow_rays_traced"] for r in rounds)
    meta["shadow_rays_per_second"] = meta["shadow_rays"] / wall if wall > 0 else 0.0
    meta["rendered_samples"] = meta["samples"]
    if pass_size is not None:
        meta["pass_size"] = pass_size
    return SelectiveResult(mean, var, acc.count.reshape(h, w), meta, region=region_map,
                           regions=records)


def region_attributes(result: SelectiveResult) -> dict:
    """The per-region EXR attributes, `manylights:region.<id>.<key>`."""
    out = {}
    for rec in result.regions:
        for k, v in rec.items():
            if k == "id" or v is None:
                continue
            if isinstance(v, (list, tuple)):
                v = " ".join(f"{x:g}" for x in v)
            out[f"manylights:region.{rec['id']}.{k}"] = v
    return out
