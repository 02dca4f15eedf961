"""A variance plan's decisions (manylights.selective.budget) from a made-up pilot, without a
device: the budget shared by error, its note, the round's share, and the choice of "auto"
estimators as new options (the inputs left as they were)."""

import copy

import numpy as np
import pytest

from manylights.renderer.accumulate import Accumulator
from manylights.renderer.options import RenderOptions
from manylights.selective.allocation import Trial, trial_pixels
from manylights.selective.budget import choose_auto_estimators, pilot_options, plan_budget
from manylights.selective.maps import region_pixels
from manylights.selective.pilot import Pilot
from manylights.selective.plan import Plan, Region, VarianceMap

W = H = 16
POWER, UNIFORM = RenderOptions("power"), RenderOptions("uniform")


def made_up_pilot(relvar=(1.0, 4.0), uniform_ratio=(10.0, 0.1), samples=None) -> Pilot:
    """Region 0 the left half, region 1 the right; per-sample relative variances relvar[r]
    with power (the pilot's), uniform_ratio[r] times those with uniform, same cost."""
    region = np.zeros((H, W), np.uint8)
    region[:, W // 2:] = 1
    a = np.asarray(relvar)[region.ravel()]
    tpix = trial_pixels(W, H, 2)
    trials = [Trial(POWER, "power", a[tpix], 1e-6),
              Trial(UNIFORM, "uniform", a[tpix] * np.asarray(uniform_ratio)[region.ravel()[tpix]],
                    1e-6)]
    return Pilot(POWER, Accumulator(W * H), 4, a, region, 1e-6, trials,
                 [{"estimator": "power"}, {"estimator": "uniform"}], tpix,
                 4 * W * H if samples is None else samples, {})


def plan(budget=10.0, floor_share=0.25, rounds=1, estimator="auto") -> Plan:
    vm = VarianceMap(pilot_spp=4, quantiles=(0.5,), estimators=("power", "uniform"),
                     rounds=rounds, floor_share=floor_share)
    return Plan([Region(i, estimator=estimator, spp="auto") for i in range(2)], map=vm,
                budget=budget, defaults={"estimator": "power"})


def test_the_budget_goes_by_the_square_root_of_relative_variance_and_keeps_the_pilot():
    p, pilot = plan(), made_up_pilot()
    groups = region_pixels(pilot.region_map)
    b = plan_budget(p, pilot_options(p, pilot), groups, pilot, 1, pilot.samples, W * H)
    assert b.reused == {0: 4, 1: 4} and b.floors == {0: 4, 1: 4} and b.note is None
    assert b.stats[0].relvar_per_sample == 1.0 and b.stats[1].relvar_per_sample == 4.0
    new = sum(len(groups[r]) * (b.spp[r] - 4) for r in (0, 1))
    left = 10 * W * H - pilot.samples
    assert left - len(groups[0]) < new <= left        # spent to within one count
    assert b.spp[1] / b.spp[0] == pytest.approx(2.0, abs=0.15)   # sqrt(4 / 1)


def test_the_note_is_about_the_whole_budget_not_the_rounds_share():
    pilot = made_up_pilot(samples=4 * W * H + 2 * 4 * len(trial_pixels(W, H, 2)))
    groups = region_pixels(pilot.region_map)
    # Floors of 8 spp: they fit in the whole budget, not in the first of three rounds' share.
    p = plan(budget=16, floor_share=0.5, rounds=3)
    b = plan_budget(p, pilot_options(p, pilot), groups, pilot, 1, pilot.samples, W * H, 1 / 3)
    assert b.spp == {0: 8, 1: 8} and b.note is None
    # Floors of 15 spp fit in neither.
    p = plan(budget=16, floor_share=0.9)
    b = plan_budget(p, pilot_options(p, pilot), groups, pilot, 1, pilot.samples, W * H)
    assert b.spp == {0: 15, 1: 15} and "below what the pilot" in b.note


def test_auto_estimators_are_new_options_where_a_candidate_is_surely_better():
    p, pilot = plan(), made_up_pilot()
    before_plan, before_pilot = copy.deepcopy(p), copy.deepcopy(pilot)
    groups = region_pixels(pilot.region_map)
    first = plan_budget(p, pilot_options(p, pilot), groups, pilot, 1, pilot.samples, W * H)
    choice = choose_auto_estimators(p, pilot, first.spp)
    # Uniform is 10x worse on the left and 10x better on the right, on every trial pixel.
    assert choice.options == {0: POWER, 1: UNIFORM}
    assert choice.records[0]["chosen"] == "power" and choice.records[1]["chosen"] == "uniform"
    assert p == before_plan and pilot.trials[1].options == before_pilot.trials[1].options
    # With uniform no better than power's discounted score anywhere, every region keeps power.
    same = made_up_pilot(uniform_ratio=(1.0, 1.0))
    assert choose_auto_estimators(p, same, first.spp).options == {0: POWER, 1: POWER}
    # No auto estimators: nothing to choose.
    fixed = plan(estimator="power")
    assert choose_auto_estimators(fixed, pilot, first.spp).options == {}
