"""Held-out decisions (manylights.selective.heldout) and time budgets on PoCL: no pixel's own
samples decide its region or first-round count, every pixel is still bit for bit a full
render with its options and final count, a budget in seconds is kept, the trial is bounded
and on samples of its own, and the own scheme's bias is measured against the held-out one's."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from manylights.lights.registry import REGISTRY
from manylights.renderer.loop import render
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene
from manylights.scene.mitsuba_xml import load_scene
from manylights.selective.maps import held_out_mean
from manylights.selective.pilot import TRIAL_SEED_OFFSET, held_out_pilot
from manylights.selective.plan import Plan, Region, VarianceMap
from manylights.selective.render import render_selective

from full_renders import H, W, full

ROOT = Path(__file__).resolve().parents[2]
Q = (0.5, 0.9)


def plan(budget=24, rounds=3, estimators=("power", "uniform"), estimator=None, **kw):
    vm = VarianceMap(pilot_spp=4, estimator=estimator, quantiles=Q, smooth=2, rounds=rounds,
                     estimators=estimators, trial_stride=2, **kw)
    auto = "auto" if estimators else None
    return Plan([Region(i, estimator=auto, spp="auto") for i in range(3)], map=vm,
                budget=budget, defaults={"estimator": "power"})


def assert_every_pixel_is_a_full_render(res, scene, ds, seed):
    """Each pixel equals the pixel of a full render with its region's options and its own
    final count."""
    est = {r["id"]: RenderOptions(r["estimator"]) for r in res.regions}
    checked = 0
    for rid, o in est.items():
        inside = res.region == rid
        for n in np.unique(res.samples[inside]):
            m = inside & (res.samples == n)
            ref = full(scene, ds, o, int(n), seed)
            assert np.array_equal(res.mean[m], ref.mean[m])
            assert np.array_equal(res.variance[m], ref.variance[m])
            checked += int(m.sum())
    assert checked == W * H


def test_held_out_mean_is_the_neighbours_mean_without_the_pixel():
    rng = np.random.default_rng(1)
    a = rng.lognormal(0, 1, (9, 11))
    valid = rng.random(a.shape) > 0.25
    mean, count = held_out_mean(a, 2, valid)
    for y in range(9):
        for x in range(11):
            around = [a[v, u] for v in range(max(y - 2, 0), min(y + 3, 9))
                      for u in range(max(x - 2, 0), min(x + 3, 11))
                      if (v, u) != (y, x) and valid[v, u]]
            assert count[y, x] == len(around)
            assert mean[y, x] == pytest.approx(np.mean(around) if around else 0.0)
    # A pixel's own value never moves its own mean, however far it moves (bit for bit).
    valid[4, 5] = True
    mean, count = held_out_mean(a, 2, valid)
    b = a.copy()
    b[4, 5] *= 1e6
    assert held_out_mean(b, 2, valid)[0][4, 5] == mean[4, 5]
    assert held_out_mean(b, 2, valid)[0][4, 6] != mean[4, 6]


def test_the_map_comes_from_the_neighbours_and_every_pixel_is_a_full_render(scene, ds):
    p = plan(estimators=(), estimator="power")
    res = render_selective(scene, p, seed=3, device_scene=ds)
    # The map: the quantiles of the pilot's relative variance from each pixel's 5 x 5
    # neighbours without the pixel (the pilot: a full 4-spp render with power).
    pilot = full(scene, ds, RenderOptions("power"), 4, 3)
    smoothed = held_out_pilot(pilot.accumulator, 4, 2, H, W)
    expect = np.searchsorted(np.quantile(smoothed, Q), smoothed, side="left")
    assert np.array_equal(res.region, expect)
    # Counts per pixel, more where the error is, each pixel a full render with its count.
    assert len(np.unique(res.samples)) > 3
    mean_spp = [res.samples[res.region == r].mean() for r in range(3)]
    assert mean_spp[0] < mean_spp[2]
    assert_every_pixel_is_a_full_render(res, scene, ds, 3)
    # The budget: every rendered sample once, the pilot's included.
    rendered = res.metadata["rendered_samples"]
    assert 0.97 * 24 * W * H <= rendered <= 24 * W * H
    assert res.metadata["samples"] == res.samples.sum()
    assert [r["round"] for r in res.metadata["refinement"]] == [1, 2, 3]


def test_auto_estimators_choose_on_the_trials_own_samples(scene, ds):
    res = render_selective(scene, plan(), seed=5, device_scene=ds)
    pilot = res.metadata["pilot"]
    assert pilot["decisions"] == "held-out" and pilot["trial_seed"] == (5 + TRIAL_SEED_OFFSET) % 2**32
    # Samples rendered: the trial (kept apart), the whole pilot, and what the regions add.
    kept = {r["id"]: r["reused_pilot_spp"] for r in res.regions}
    added = sum(int(res.samples[res.region == rid].sum()) - kept[rid] * r["pixels"]
                for rid, r in zip(kept, res.regions))
    assert res.metadata["rendered_samples"] == pilot["trial_samples"] + 4 * W * H + added
    for rec in res.regions:
        assert rec["allocation"]["chosen"] == rec["estimator"]
        assert 0.0 <= rec["allocation"]["flip_rate"] <= 1.0
        assert rec["reused_pilot_spp"] == (4 if rec["estimator"] == pilot["estimator"] else 0)
    assert 0.0 <= pilot["choice"]["flip_rate"] <= 1.0
    assert_every_pixel_is_a_full_render(res, scene, ds, 5)


def test_a_time_budget_is_kept_and_its_record_says_where_it_went(scene, ds):
    budget = 1.5
    p = replace(plan(), budget=None, budget_seconds=budget, regions=dict(plan().regions))
    res = render_selective(scene, p, seed=2, device_scene=ds)
    t = res.metadata["time"]
    assert t["budget_seconds"] == budget
    assert abs(t["render_seconds"] - budget) <= 0.05 * budget, t
    # Start-up (programs built and warmed up) is not render time; the phases are.
    assert set(t["phases"]) >= {"trial", "pilot", "decisions", "rounds", "finish"}
    assert sum(t["phases"].values()) <= t["render_seconds"] + 1e-6
    assert sum(r["seconds"] for r in res.regions) <= t["phases"]["rounds"] + 1e-6
    assert all(r["samples"] > 0 and r["seconds"] > 0 for r in res.regions)
    # However the budget stopped it, every pixel is a full render with its count.
    assert_every_pixel_is_a_full_render(res, scene, ds, 2)
    # The trial is bounded: each candidate at most its share, or its probe.
    pilot = res.metadata["pilot"]
    share = pilot["trial_share_seconds_per_candidate"]
    assert share == pytest.approx(0.1 * budget / 2)
    for tr in pilot["trial"]:
        assert tr["seconds"] <= 1.5 * share or tr["trial_pixels"] <= 64


def test_budget_seconds_is_checked():
    from manylights.errors import ManylightsError
    with pytest.raises(ManylightsError, match="budget_seconds: give budget"):
        replace(plan(), budget_seconds=2.0, regions=dict(plan().regions))
    with pytest.raises(ManylightsError, match="budget_seconds: a time budget is a positive"):
        replace(plan(), budget=None, budget_seconds=-1.0, regions=dict(plan().regions))
    with pytest.raises(ManylightsError, match='decisions = "held-out"'):
        replace(plan(decisions="own"), budget=None, budget_seconds=2.0,
                regions=dict(plan().regions))
    with pytest.raises(ManylightsError, match="map.variance.decisions"):
        plan(decisions="mine")


def test_registry_candidates_include_every_estimator(scene, ds):
    p = plan(budget=12, rounds=1, estimators=("registry",), trial_share=0.05)
    names = [o.estimator for o in p.map.candidate_options(p.default_options())]
    assert sorted(names) == sorted(REGISTRY) and "tree" in names
    res = render_selective(scene, p, seed=1, device_scene=ds)
    labels = [t["label"] for t in res.metadata["pilot"]["trial"]]
    assert labels == names
    # Costly candidates render fewer trial pixels, none fewer than its probe; one whose
    # smallest trial would not fit in its share is skipped, and the record says why.
    for t in res.metadata["pilot"]["trial"]:
        if t["skipped"]:
            assert t["trial_pixels"] == 0 and t["samples"] == 0 and "over its share" in t["skipped"]
        else:
            assert t["trial_pixels"] >= 8 and t["samples"] == 4 * t["trial_pixels"]
    assert sum(not t["skipped"] for t in res.metadata["pilot"]["trial"]) >= 3
    assert res.metadata["nonfinite_samples"] == 0


def test_one_estimator_plans_report_the_neyman_bound_beside_their_gain(scene, ds):
    res = render_selective(scene, plan(estimators=(), estimator="power"), seed=4,
                           device_scene=ds)
    a = res.metadata["allocation"]
    assert a["one_estimator"] and a["pixels"] == W * H
    assert a["neyman_bound"] >= a["allocation_gain"] > 1.0
    assert a["share_of_bound"] == pytest.approx(a["allocation_gain"] / a["neyman_bound"])


# ---- bias ---------------------------------------------------------------------------------

@pytest.mark.slow
def test_own_sample_decisions_are_biased_low_and_held_out_ones_are_not(scene, ds):
    """The mean over pixels of the signed relative error (x - ref) / sqrt(ref^2 + 0.01),
    averaged over R = 40 seeds, against a 4096-spp RIS reference (another estimator and
    seed), 64 x 64, power, budget 16, three rounds. Measured: the own scheme's is -0.0025
    with a standard error of 0.0005 (z about -5), the held-out scheme's -0.0003 +- 0.0005.
    Power: a bias of the own scheme's size gives z < -3 with probability about 0.97; an
    unbiased scheme passes |z| < 3 with probability 0.997."""
    s = load_scene(ROOT / "scenes" / "cornell-36.xml")
    s.sensor.width = s.sensor.height = 64
    d = DeviceScene(s)
    ref = render(s, RenderOptions("ris", candidates=4), spp=4096, seed=999,
                 renderer=d.renderer(RenderOptions("ris", candidates=4))).mean
    scale = np.sqrt(ref * ref + 1e-2)
    z = {}
    for decisions in ("own", "held-out"):
        vm = VarianceMap(pilot_spp=4, estimator="power", quantiles=(0.3, 0.5, 0.7, 0.8, 0.9,
                                                                     0.95, 0.98),
                         smooth=2, rounds=3, decisions=decisions)
        p = Plan([Region(i, spp="auto") for i in range(8)], map=vm, budget=16,
                 defaults={"estimator": "power"})
        err = [float(((render_selective(s, p, seed=k, device_scene=d).mean - ref)
                      / scale).mean()) for k in range(1, 41)]
        z[decisions] = np.mean(err) / (np.std(err, ddof=1) / math.sqrt(len(err)))
    assert z["own"] < -3.0, z
    assert abs(z["held-out"]) < 3.0, z


def test_adaptive_sampling_keeps_a_time_budget(scene, ds):
    from manylights.selective.adaptive import render_adaptive
    budget = 1.0
    res = render_adaptive(scene, 0.005, "power", seed=4, pilot_spp=4, device_scene=ds,
                          time_budget=budget)
    t = res.metadata["time"]
    assert abs(t["render_seconds"] - budget) <= 0.05 * budget, t
    assert t["stopped_by_budget"] and not res.partial
    # The levels went past the scene's 64 spp, where the error is highest.
    assert res.samples.max() > 64 and len(np.unique(res.samples)) > 2
    for n in np.unique(res.samples):
        m = res.samples == n
        ref = full(scene, ds, RenderOptions("power"), int(n), 4)
        assert np.array_equal(res.mean[m], ref.mean[m])


def test_cli_time_budget(tmp_path):
    import json
    import subprocess
    import sys
    text = (ROOT / "scenes" / "cornell-36.xml").read_text()
    text = text.replace('name="width" value="256"', f'name="width" value="{W}"')
    text = text.replace('name="height" value="256"', f'name="height" value="{H}"')
    sc = tmp_path / "small.xml"
    sc.write_text(text)
    out = tmp_path / "a.exr"

    def run(*args):
        return subprocess.run([sys.executable, "-m", "manylights", "render", str(sc), "-o",
                               str(out), "--quiet", "--no-png", *map(str, args)],
                              capture_output=True, text=True, timeout=600)
    r = run("--time-budget", 1)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "manylights: error: --time-budget is for --adaptive (a plan sets budget_seconds)"]
    r = run("--adaptive", 0.005, "--time-budget", 1, "--estimator", "power")
    assert r.returncode == 0, r.stderr
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["time"]["budget_seconds"] == 1.0
    assert abs(rec["time"]["render_seconds"] - 1.0) <= 0.05
