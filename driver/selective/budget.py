"""What a plan decides before its regions render: each region's options (the "auto"
estimators chosen from the trial) and samples per pixel (the "auto" spp shared out of the
budget by the pilot's statistics). Each decision is a named result computed once; the
arithmetic is manylights.selective.allocation's."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from manylights.renderer.options import RenderOptions
from manylights.selective.allocation import allocate, choice_flip_rate, choose_estimators
from manylights.selective.pilot import Pilot, RegionStatistics, region_statistics
from manylights.selective.plan import AUTO, OPTION_KEYS, Plan, Region


@dataclass
class Budget:
    """Samples per pixel of each rendered region of a plan."""
    spp: dict[int, int]
    reused: dict[int, int]                  # the pilot's samples each region keeps
    floors: dict[int, int]                  # the least spp each region may get
    stats: dict[int, RegionStatistics]      # of the "auto"-spp regions that have pixels
    note: str | None                        # why the budget did not fit, if it did not


def plan_budget(plan: Plan, opts: dict[int, RenderOptions], groups: dict, pilot: Pilot | None,
                default_spp: int, done_samples: int, num_pixels: int,
                share: float = 1.0) -> Budget:
    """The regions' spp with options `opts`: fixed, or for the "auto" regions a share of
    the budget left after the pilot (`done_samples`) and the fixed-spp regions, by their
    statistics (allocation.allocate). `share`: the part of that the auto regions spend now
    (the first of several rounds: VarianceMap.rounds); the note is about the whole."""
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
        whole = plan.budget * num_pixels - fixed
        stats = {rid: region_statistics(opts[rid], groups[rid], pilot) for rid in auto}
        n_auto, _ = allocate({rid: len(groups[rid]) for rid in auto},
                             {rid: s.relvar_per_sample for rid, s in stats.items()},
                             {rid: s.seconds_per_sample for rid, s in stats.items()},
                             floors, reused, whole * share)
        # The floors' samples against the whole budget (allocate's own test at share 1).
        if sum(len(groups[rid]) * (floors[rid] - reused[rid]) for rid in auto) > whole:
            note = f"budget {plan.budget} is below what the pilot and the fixed regions take"
        spp_of.update(n_auto)
    for rid, n in spp_of.items():   # regions with no pixels
        if n == "auto":
            spp_of[rid] = floors[rid]
    return Budget(spp_of, reused, floors, stats, note)


def auto_options(region: Region, candidate: RenderOptions, raw: dict) -> RenderOptions:
    """An auto region's options: the candidate's, with the keys the region sets that the
    candidate does not (the region's keys include the plan's defaults, on which the
    candidates were built, so only the region's own keys change anything)."""
    own = {k: getattr(region, k) for k in OPTION_KEYS
           if k != "estimator" and k not in raw and getattr(region, k) is not None}
    return replace(candidate, **own).validate()


def _auto_regions(plan: Plan) -> list[int]:
    return [rid for rid, r in plan.regions.items() if not r.constant and r.estimator == AUTO]


def pilot_options(plan: Plan, pilot: Pilot) -> dict[int, RenderOptions]:
    """Every "auto"-estimator region with the pilot's options (whose samples it would
    keep): what the budget is first worked out with, before the estimators are chosen."""
    i = pilot.trial_of(pilot.options)
    raw = pilot.trial_raw[i] if i is not None else {"estimator": pilot.options.estimator}
    return {rid: auto_options(plan.regions[rid], pilot.options, raw)
            for rid in _auto_regions(plan)}


@dataclass
class EstimatorChoice:
    """The options of the "auto"-estimator regions, and each one's record of the choice."""
    options: dict[int, RenderOptions]
    records: dict[int, dict]


def choose_auto_estimators(plan: Plan, pilot: Pilot, spp: dict[int, int]) -> EstimatorChoice:
    """The options of the regions whose estimator is "auto", with spp[rid] samples each if
    they render as the pilot. A region that keeps the pilot's n0 samples of n needs n - n0
    new ones: another candidate is taken only if its score (relative variance x cost) is
    below the pilot's times (n - n0) / n, i.e. only if in the time of those n - n0 samples
    it reaches a lower variance than the n samples would."""
    auto = _auto_regions(plan)
    if not auto:
        return EstimatorChoice({}, {})
    if not any(t.pixels for t in pilot.trials):
        # No candidate could be tried within the trial's share: the pilot's everywhere.
        raw = {"estimator": pilot.options.estimator}
        why = "the pilot's (no candidate fitted in the trial's share)"
        return EstimatorChoice({rid: auto_options(plan.regions[rid], pilot.options, raw)
                                for rid in auto},
                               {rid: {"chosen": pilot.options.estimator, "chosen_by": why,
                                      "flip_rate": 0.0} for rid in auto})
    cands = [t.options for t in pilot.trials]
    keep = pilot.trial_of(pilot.options)
    fallback = keep if keep is not None else int(np.argmin([t.cost() for t in pilot.trials]))
    discount = {}
    for rid in auto:
        n = spp[rid]
        kept = pilot.spp if (plan.regions[rid].seed_offset == 0 and n >= pilot.spp) else 0
        discount[rid] = (n - kept) / n
    trial_region = pilot.region_map.ravel()[pilot.trial_pixels]
    choice, scores = choose_estimators(pilot.trials, trial_region, auto, fallback, keep, discount)
    # How often a trial drawn again would choose otherwise (a run with another seed).
    flips = choice_flip_rate(pilot.trials, trial_region, auto, fallback, choice, keep, discount)
    options, records = {}, {}
    for rid in auto:
        i = choice[rid]
        options[rid] = auto_options(plan.regions[rid], cands[i], pilot.trial_raw[i])
        records[rid] = {**scores[rid], "chosen": pilot.trials[i].label,
                        "flip_rate": flips[rid]}
    return EstimatorChoice(options, records)
