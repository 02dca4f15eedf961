"""Selective rendering: the regions of one image rendered with their own estimator, options
and budget (a plan: manylights.selective.plan), as jobs whose passes the one pass loop runs.

For a variance map, the trial and pilot come first (manylights.selective.pilot), then the
plan's decisions (manylights.selective.budget), the regions' jobs, and the later rounds
(manylights.selective.rounds). Adaptive sampling is manylights.selective.adaptive.

A pixel's samples depend only on (seed, pixel, sample index) and are merged in sample
order, so every rendered pixel of a selective or adaptive render is bit for bit the same
pixel of a full render with its region's options, seed (+ the region's seed offset) and
final sample count.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from manylights.renderer.accumulate import Accumulator
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene
from manylights.renderer.passloop import check_spp
from manylights.renderer.progress import Progress
from manylights.scene.model import Scene
from manylights.selective.adaptive import relative_error, render_adaptive
from manylights.selective.budget import (Budget, choose_auto_estimators, pilot_options,
                                         plan_budget)
from manylights.selective.clock import Clock, Phase
from manylights.selective.heldout import AutoRegion, floors as heldout_floors, run_rounds
from manylights.selective.jobs import (Job, Renderers, as_options, device_scene_for,
                                       job_pass_size, render_jobs)
from manylights.selective.maps import region_pixels
from manylights.selective.pilot import Pilot, trial_ratio, variance_pilot
from manylights.selective.plan import AUTO, Plan, VarianceMap
from manylights.selective.plan_file import load_plan
from manylights.selective.records import (SelectiveResult, allocation_record, jobs_record,
                                          map_source, metadata, region_attributes)
from manylights.selective.rounds import refine

# Importable from here, where callers have found them.
__all__ = ["SelectiveResult", "region_attributes", "relative_error", "render_adaptive",
           "render_selective"]


@dataclass
class _Decision:
    """What the plan decided before its regions render."""
    options: dict[int, RenderOptions]    # per rendered region
    budget: Budget
    allocation: dict[int, dict]          # per region whose estimator or spp was decided


def _decide(plan: Plan, opts: dict[int, RenderOptions], groups: dict, pilot: Pilot | None,
            default_spp: int, num_pixels: int) -> _Decision:
    """The regions' options and budget. With a pilot, auto estimators: first every auto
    region with the pilot's options (whose samples it would keep), to know each region's
    spp; then a region switches to another candidate only where that is better for the time
    the region would have spent; then the budget with the chosen options (for the first of
    the map's rounds, when it has several: the rest is spent by rounds.refine)."""
    if pilot is None:
        return _Decision(opts, plan_budget(plan, opts, groups, None, default_spp, 0,
                                           num_pixels), {})
    first = plan_budget(plan, {**opts, **pilot_options(plan, pilot)}, groups, pilot,
                        default_spp, pilot.samples, num_pixels)
    choice = choose_auto_estimators(plan, pilot, first.spp)
    opts = {**opts, **choice.options}
    budget = plan_budget(plan, opts, groups, pilot, default_spp, pilot.samples, num_pixels,
                         1.0 / plan.map.rounds)
    allocation = {rid: dict(rec) for rid, rec in choice.records.items()}
    for rid, st in budget.stats.items():
        allocation.setdefault(rid, {}).update(relvar_per_sample=st.relvar_per_sample,
                                              seconds_per_sample=st.seconds_per_sample)
    return _Decision(opts, budget, allocation)


def _regions(plan: Plan, decision: _Decision, groups: dict, renderers: Renderers,
             pilot: Pilot | None, base: RenderOptions, seed: int,
             pass_size: int | None, skip=frozenset()) -> tuple[list[Job], list[dict]]:
    """Each rendered region's job (but those of the regions in `skip`, which their rounds
    render), and every region's record (its numbers so far)."""
    jobs, records = [], []
    budget = decision.budget
    for rid in sorted(plan.regions):
        r = plan.regions[rid]
        pixels = groups.get(rid, np.zeros(0, np.uint32))
        rec = {"id": rid, "name": r.name, "pixels": int(len(pixels)),
               "kind": "constant" if r.constant else "render"}
        records.append(rec)
        if r.constant:
            rec.update(color=[float(c) for c in r.color], spp=0, spp_requested=0, samples=0,
                       kernel_seconds=0.0, seconds=0.0, shadow_rays_traced=0, passes=0)
            continue
        o = decision.options.get(rid) or (pilot.options if pilot else base)
        rec.update(renderers.record(o))
        rec.update(spp_requested=int(budget.spp[rid]), seed=(seed + r.seed_offset) % 2**32,
                   reused_pilot_spp=int(budget.reused[rid]) if len(pixels) else 0)
        if rid in decision.allocation:
            rec["allocation"] = decision.allocation[rid]
        if not len(pixels) or rid in skip:
            continue   # no program is built for a region the map does not use
        rend = renderers.get(o)
        jobs.append(Job(rid, rend, pixels, int(budget.spp[rid]), rec["seed"],
                        job_pass_size(rend, pixels, pass_size), start=budget.reused[rid]))
    return jobs, records


def _keep_pilot(acc: Accumulator, keep: list[np.ndarray], pilot: Pilot) -> None:
    """The pixels (lists of the regions that continue from the pilot) take its sums (in one
    copy when all do)."""
    if keep:
        index = None if sum(map(len, keep)) == acc.num_pixels else np.concatenate(keep)
        for name in ("sum", "sum_sq", "count"):
            if index is None:
                getattr(acc, name)[:] = getattr(pilot.acc, name)
            else:
                getattr(acc, name)[index] = getattr(pilot.acc, name)[index]
    acc.nonfinite += pilot.acc.nonfinite


def _finish(records: list[dict], jobs: list[Job], acc: Accumulator, groups: dict):
    """The image's mean and variance (constant regions painted), and the regions' records
    completed with what their jobs did."""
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
        counts = acc.count[pixels] if pixels is not None else np.zeros(1, np.int64)
        # spp: the region's first round (every pixel has at least that many samples, unless
        # the render stopped early); the spread after the later rounds beside it. A first
        # round of per-pixel counts (held-out decisions): the least of them.
        if pixels is None:
            spp = rec["spp_requested"]
        elif js and js[0].ranges is None:
            spp = js[0].done
        else:
            spp = int(counts.min())
        rendered = sum(j.rendered() for j in js)
        rec.update(spp=spp, spp_min=int(counts.min()), spp_max=int(counts.max()),
                   mean_spp=float(counts.mean()), samples=int(counts.sum()),
                   rendered_samples=int(rendered), **jobs_record(js))
        rec["seconds_per_sample"] = rec["seconds"] / rendered if rendered else None
    return mean, var


def _startup(scene, plan: Plan, base: RenderOptions, opts: dict, device, device_scene,
             clock: Clock) -> tuple[DeviceScene, Renderers]:
    """The device scene and the programs the render will need that can be known now (every
    candidate's, the pilot's, the fixed regions'), built and warmed up: start-up, which
    the clock keeps apart from render time."""
    t0 = time.perf_counter()
    ds = device_scene_for(scene, device, device_scene)
    clock.add_startup(time.perf_counter() - t0)
    renderers = Renderers(scene, ds, clock)
    needed = list(opts.values())
    if isinstance(plan.map, VarianceMap):
        default = plan.default_options(base)
        needed += plan.map.candidate_options(default)
        if plan.map.estimator is not None:
            needed.append(default.with_(estimator=plan.map.estimator))
        elif not plan.map.estimators:
            needed.append(default.validate())
    for o in dict.fromkeys(needed):
        renderers.get(o)
    return ds, renderers


def _held_out(plan: Plan, opts: dict, groups: dict, pilot: Pilot, renderers: Renderers,
              acc: Accumulator, base: RenderOptions, default_spp: int, seed: int,
              pass_size: int | None, clock: Clock, bar: Progress, should_stop, w: int,
              h: int):
    """A variance plan with held-out decisions: the auto estimators, the fixed regions'
    jobs, then the auto regions' rounds (manylights.selective.heldout)."""
    num_pixels = w * h
    auto = [rid for rid, r in plan.regions.items() if not r.constant and r.spp == "auto"]
    with Phase(clock, "decisions"):
        if plan.budget_seconds is not None:
            mean_spp = max(plan.budget_seconds / (num_pixels * pilot.seconds_per_sample), 1.0)
        else:
            mean_spp = float(plan.budget) if plan.budget is not None else float(default_spp)
        first = {rid: max(int(round(mean_spp)), 1) for rid in plan.regions}
        choice = choose_auto_estimators(plan, pilot, first)
        opts = {**opts, **{rid: o for rid, o in pilot_options(plan, pilot).items()
                           if rid not in choice.options}, **choice.options}
        spp_of, reused = {}, {}
        for rid, r in plan.regions.items():
            if r.constant:
                continue
            o = opts.get(rid, pilot.options)
            n = default_spp if r.spp is None else r.spp
            keeps = o == pilot.options and r.seed_offset == 0
            if n != "auto":
                keeps = keeps and n >= pilot.spp
            reused[rid] = pilot.spp if keeps else 0
            spp_of[rid] = n
        regions = []
        for rid in auto:
            if rid not in groups:
                continue
            o = opts.get(rid, pilot.options)
            i = pilot.trial_of(o)
            cost = (pilot.seconds_per_sample if o == pilot.options or i is None
                    else pilot.trials[i].seconds_per_sample)
            regions.append(AutoRegion(rid, groups[rid], renderers.get(o),
                                      (seed + plan.regions[rid].seed_offset) % 2**32,
                                      reused[rid], cost,
                                      trial_ratio(o, groups[rid], pilot)))
        least = heldout_floors(plan, regions, num_pixels)
        for rid in auto:
            spp_of[rid] = least.get(rid, reused.get(rid, 0) or 1)
        allocation = {rid: dict(rec) for rid, rec in choice.records.items()}
        decision = _Decision(opts, Budget(spp_of, reused, {}, {}, None), allocation)
        jobs, records = _regions(plan, decision, groups, renderers, pilot, base, seed,
                                 pass_size, skip=set(auto))
        keep = [g.pixels for g in regions if g.start] + [j.pixels for j in jobs if j.start]
        _keep_pilot(acc, keep, pilot)
    rounds = run_rounds(plan, regions, jobs, acc, pilot, clock, w, h, pilot.samples, bar=bar,
                        should_stop=should_stop, pass_size=pass_size)
    return rounds, records, decision


def render_selective(scene: Scene, plan: Plan | str | os.PathLike, seed: int = 0,
                     device: str | None = None, progress: bool = False, should_stop=None, *,
                     spp: int | None = None, options: RenderOptions | str | None = None,
                     pass_size: int | None = None,
                     device_scene: DeviceScene | None = None) -> SelectiveResult:
    """Render `plan` (a Plan or a plan file). Regions inherit `options` (default
    RenderOptions()) and `spp` (default: the scene's) for what they leave unset.
    `should_stop()` is asked after every pass; yes ends the render there, marked partial.
    A plan with budget_seconds renders for that long, start-up apart (its record's
    "time")."""
    wall0 = time.perf_counter()
    if not isinstance(plan, Plan):
        plan = load_plan(plan)
    base = as_options(options)
    default_spp = check_spp(scene.sensor.spp if spp is None else spp)
    w, h = scene.sensor.width, scene.sensor.height
    num_pixels = w * h
    # Everything that can be checked without rendering is checked before the first pass.
    if not isinstance(plan.map, VarianceMap):
        region_map = plan.region_map(w, h)
    opts = {rid: r.options(base) for rid, r in plan.regions.items()
            if not r.constant and r.estimator != AUTO}
    clock = Clock(plan.budget_seconds)
    ds, renderers = _startup(scene, plan, base, opts, device, device_scene, clock)
    clock.start()
    acc = Accumulator(num_pixels)
    pilot = None
    done_samples = 0
    if isinstance(plan.map, VarianceMap):
        pilot = variance_pilot(scene, plan, base, renderers, seed, pass_size, progress, clock)
        region_map, done_samples = pilot.region_map, pilot.samples
    groups = region_pixels(region_map)
    refinement, stopped_by_budget = [], False
    if pilot is not None and plan.map.held_out:
        bar = Progress(max(int((plan.budget or default_spp) * num_pixels) - done_samples, 1),
                       unit="samples", enabled=progress)
        rounds, records, decision = _held_out(plan, opts, groups, pilot, renderers, acc, base,
                                              default_spp, seed, pass_size, clock, bar,
                                              should_stop, w, h)
        partial, jobs, refinement = rounds.partial, rounds.jobs, rounds.records
        stopped_by_budget = rounds.stopped_by_budget
        bar.close()
    else:
        with Phase(clock, "decisions"):
            decision = _decide(plan, opts, groups, pilot, default_spp, num_pixels)
            jobs, records = _regions(plan, decision, groups, renderers, pilot, base, seed,
                                     pass_size)
            if pilot is not None:
                _keep_pilot(acc, [j.pixels for j in jobs if j.start], pilot)
        stats = decision.budget.stats
        total = sum((j.spp - j.start) * len(j.pixels) for j in jobs)
        later_rounds = pilot is not None and plan.map.rounds > 1 and bool(stats)
        # What the later rounds may spend: the budget less what is spent or planned now.
        later = (max(0, int(plan.budget * num_pixels) - done_samples - total)
                 if later_rounds else 0)
        bar = Progress(total + later, unit="samples", enabled=progress)
        with Phase(clock, "rounds"):
            out = render_jobs(jobs, acc, bar=bar, should_stop=should_stop)
            partial = out.partial
            if later_rounds and not partial:
                rounds = refine(plan, jobs, acc, stats, groups, w, h,
                                int(plan.budget * num_pixels), done_samples, bar=bar,
                                bar_at=out.tally.samples, should_stop=should_stop,
                                pass_size=pass_size)
                partial, refinement, jobs = rounds.partial, rounds.records, jobs + rounds.jobs
        bar.close()

    with Phase(clock, "finish"):
        mean, var = _finish(records, jobs, acc, groups)
        allocation = allocation_record(records, acc, groups, pilot)
    wall = time.perf_counter() - wall0
    note = decision.budget.note
    pilot_record = pilot.record if pilot else None
    meta = metadata(scene, ds, list(renderers.by_options.values()), records, acc, seed, wall,
                    partial, plan=plan.name, map_source=map_source(plan), pilot=pilot_record,
                    budget=plan.budget, notes=[note] if note else [])
    if pass_size is not None:
        meta["pass_size"] = pass_size
    if refinement:
        meta["refinement"] = refinement
    if allocation is not None:
        meta["allocation"] = allocation
    meta["time"] = {**clock.record(), "stopped_by_budget": stopped_by_budget}
    # Samples rendered, as opposed to kept: the pilot's (and its trial's) once, in full.
    meta["rendered_samples"] = done_samples + sum(j.rendered() for j in jobs)
    if pilot_record is not None:
        # The pilot's cost belongs to the whole image, not to a region.
        meta["kernel_seconds"] += pilot_record["kernel_seconds"]
        meta["shadow_rays"] += pilot_record["shadow_rays_traced"]
        meta["shadow_rays_per_second"] = meta["shadow_rays"] / wall if wall > 0 else 0.0
    return SelectiveResult(mean.reshape(h, w, 3), var.reshape(h, w, 3),
                           acc.count.reshape(h, w), meta, region=region_map, regions=records)
