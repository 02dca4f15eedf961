"""Selective and adaptive rendering on PoCL: each pixel bit for bit equal to a full render
with its region's options, no recompilation when the map changes, outputs, CLI errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from manylights.renderer import program as kernels
from manylights.renderer.options import RenderOptions
from manylights.renderer.output import read_exr
from manylights.selective.maps import Disc, Rect, ShapesMap, relative_variance
from manylights.selective.plan import Plan, Region, VarianceMap
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.selective.render import relative_error, render_adaptive, render_selective

from full_renders import H, W, full

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"
PLANS = ROOT / "scenes" / "plans"


def assert_pixels_equal(result, reference, mask):
    assert mask.any()
    assert np.array_equal(result.mean[mask], reference.mean[mask])
    assert np.array_equal(result.variance[mask], reference.variance[mask])
    assert np.array_equal(result.samples[mask], reference.samples[mask])


PATH3 = RenderOptions(integrator="path", max_depth=3)


def three_regions():
    return Plan([Region(0, estimator="power", spp=12),
                 Region(1, spp=5, integrator="path", max_depth=3, seed_offset=4),
                 Region(2, spp=7, name="uniform direct")],
                map=ShapesMap((Rect(0, 0, 0.5, 1, 0), Disc((0.75, 0.5), (0.3,), (1,))),
                              background=2))


def test_every_pixel_equals_a_full_render_with_its_regions_options(scene, ds):
    res = render_selective(scene, three_regions(), seed=9, device_scene=ds, pass_size=3)
    assert res.region.shape == (H, W) and set(np.unique(res.region)) == {0, 1, 2}
    for rid, options, spp, seed in [(0, RenderOptions("power"), 12, 9), (1, PATH3, 5, 13),
                                    (2, RenderOptions(), 7, 9)]:
        assert_pixels_equal(res, full(scene, ds, options, spp, seed), res.region == rid)
    recs = {r["id"]: r for r in res.regions}
    assert recs[0]["estimator"] == "power" and recs[0]["spp"] == 12
    assert recs[1]["integrator"] == "path" and recs[1]["max_depth"] == 3 and recs[1]["seed"] == 13
    assert recs[2]["name"] == "uniform direct"
    for r in recs.values():
        assert r["samples"] == r["pixels"] * r["spp"] and r["kernel_seconds"] > 0
        assert r["passes"] == -(-r["spp"] // 3)
    assert res.metadata["samples"] == sum(r["samples"] for r in recs.values())
    assert res.metadata["programs"] == 3 and res.metadata["nonfinite_samples"] == 0


def host_only_device_scene(scene, monkeypatch):
    """A DeviceScene of its own (its renderers are made afresh) whose renderers act as on a
    device without doubles: they accumulate on the host."""
    init = Renderer.__init__

    def host_only(self, *a, **k):
        init(self, *a, **k)
        self.sums_kernel = None
    monkeypatch.setattr(Renderer, "__init__", host_only)
    return DeviceScene(scene)


def refined_plan(budget=24, floor_share=0.25, rounds=3, decisions="own"):
    vm = VarianceMap(pilot_spp=4, quantiles=(0.5, 0.9), smooth=2, rounds=rounds,
                     estimators=("power", "uniform"), trial_stride=2, floor_share=floor_share,
                     decisions=decisions)
    return Plan([Region(i, estimator="auto", spp="auto") for i in range(3)], map=vm,
                budget=budget, defaults={"estimator": "power"})


def test_regions_through_the_host_equal_regions_on_the_device(scene, ds, monkeypatch):
    """A device without doubles accumulates each region on the host: the same image."""
    dev = render_selective(scene, three_regions(), seed=9, device_scene=ds, pass_size=3)
    hds = host_only_device_scene(scene, monkeypatch)
    host = render_selective(scene, three_regions(), seed=9, device_scene=hds, pass_size=3)
    assert hds._renderers and all(r.sums_kernel is None for r in hds._renderers.values())
    assert np.array_equal(dev.mean, host.mean) and np.array_equal(dev.samples, host.samples)
    assert np.array_equal(dev.variance, host.variance)


def test_the_seeds_half_red_example(scene, ds):
    res = render_selective(scene, PLANS / "half-red.toml", seed=3, spp=6, device_scene=ds)
    left = np.zeros((H, W), bool)
    left[:, :W // 2] = True
    assert np.array_equal(res.region == 0, left)
    assert np.all(res.mean[left] == [1.0, 0.0, 0.0])
    assert np.all(res.variance[left] == 0.0) and np.all(res.samples[left] == 0)
    path = full(scene, ds, RenderOptions(integrator="path", max_depth=5), 6, 3)
    assert_pixels_equal(res, path, ~left)
    assert res.regions[0]["kind"] == "constant" and res.regions[1]["integrator"] == "path"


def test_a_new_map_never_recompiles(scene, ds, monkeypatch):
    import pyopencl as cl
    plan = three_regions()
    render_selective(scene, plan, seed=1, device_scene=ds)
    programs = len(kernels._PROGRAMS)
    built = []
    real = cl.Program
    monkeypatch.setattr(cl, "Program", lambda *a, **k: built.append(a) or real(*a, **k))
    ids = np.random.default_rng(0).integers(0, 3, (H, W))
    for m in (ids, ShapesMap((Rect(0, 0, 1, 0.3, 1),), background=0)):
        plan.map = m
        res = render_selective(scene, plan, seed=1, device_scene=ds)
        assert np.array_equal(res.region, plan.region_map(W, H))
    assert built == [] and len(kernels._PROGRAMS) == programs


def test_variance_plan_reuses_its_pilot_bit_for_bit(scene, ds):
    vm = VarianceMap(pilot_spp=4, estimator="power", quantiles=(0.5, 0.9), smooth=1,
                     decisions="own")
    plan = Plan([Region(0, spp=6), Region(1, spp=16), Region(2, spp=3)], map=vm,
                defaults={"estimator": "power"})
    res = render_selective(scene, plan, seed=2, device_scene=ds)
    pilot = full(scene, ds, RenderOptions("power"), 4, 2)
    from manylights.selective.maps import variance_map
    expect = variance_map(relative_variance(pilot.mean, pilot.variance), (0.5, 0.9), 1)
    assert np.array_equal(res.region, expect)
    for rid, spp in ((0, 6), (1, 16), (2, 3)):
        assert_pixels_equal(res, full(scene, ds, RenderOptions("power"), spp, 2), res.region == rid)
    recs = {r["id"]: r for r in res.regions}
    # Regions 0 and 1 continue from the pilot's 4 samples; region 2 (3 spp) starts afresh.
    assert recs[0]["reused_pilot_spp"] == 4 and recs[2]["reused_pilot_spp"] == 0
    rendered = W * H * 4 + recs[0]["pixels"] * 2 + recs[1]["pixels"] * 12 + recs[2]["pixels"] * 3
    assert res.metadata["rendered_samples"] == rendered


def test_auto_spp_shares_the_budget_by_error(scene, ds):
    plan = Plan([Region(i, spp="auto") for i in range(3)], budget=12,
                map=VarianceMap(4, None, (0.5, 0.9), 1, decisions="own"),
                defaults={"estimator": "power"})
    res = render_selective(scene, plan, seed=2, device_scene=ds)
    spp = [r["spp"] for r in res.regions]
    assert spp[0] >= 4 and spp[0] < spp[1] < spp[2]
    assert abs(res.metadata["rendered_samples"] - 12 * W * H) <= 0.02 * 12 * W * H
    for rid in range(3):
        assert_pixels_equal(res, full(scene, ds, RenderOptions("power"), spp[rid], 2),
                            res.region == rid)


def test_auto_estimators_every_pixel_equals_a_full_render_with_the_chosen_options(scene, ds):
    vm = VarianceMap(pilot_spp=4, quantiles=(0.5, 0.9), smooth=1,
                     estimators=("power", "uniform"), trial_stride=2, decisions="own")
    plan = Plan([Region(i, estimator="auto", spp="auto") for i in range(3)], map=vm,
                budget=10, defaults={"estimator": "power"})
    res = render_selective(scene, plan, seed=5, device_scene=ds)
    pilot = res.metadata["pilot"]
    trial_px = (W // 2) * (H // 2)
    assert pilot["chosen_by"] == "trial" and pilot["trial_pixels"] == trial_px
    assert [t["label"] for t in pilot["trial"]] == ["power", "uniform"]
    # Each candidate renders the first of the trial's pixels its share of the time allows.
    assert all(8 <= t["trial_pixels"] <= trial_px and t["samples"] == 4 * t["trial_pixels"]
               and t["seconds_per_sample"] > 0 for t in pilot["trial"])
    assert pilot["trial_samples"] == sum(t["samples"] for t in pilot["trial"])
    # The map is that of a full render with the pilot's estimator (the trial pixels' samples
    # taken from its trial are the same samples).
    p = full(scene, ds, RenderOptions(pilot["estimator"]), 4, 5)
    from manylights.selective.maps import variance_map
    assert np.array_equal(res.region,
                          variance_map(relative_variance(p.mean, p.variance), (0.5, 0.9), 1))
    for rec in res.regions:
        assert rec["allocation"]["chosen"] == rec["estimator"]
        assert rec["reused_pilot_spp"] == (4 if rec["estimator"] == pilot["estimator"] else 0)
        assert_pixels_equal(res, full(scene, ds, RenderOptions(rec["estimator"]), rec["spp"], 5),
                            res.region == rec["id"])
    # Each sample rendered counted once: both trials, the pilot less the trial pixels its
    # options rendered, and what the regions add to what they kept. The budget counts them all.
    kept = next(t["trial_pixels"] for t in pilot["trial"] if t["label"] == pilot["estimator"])
    rendered = (pilot["trial_samples"] + (W * H - kept) * 4
                + sum(r["pixels"] * (r["spp"] - r["reused_pilot_spp"]) for r in res.regions))
    assert res.metadata["rendered_samples"] == rendered
    # Within the budget, short of it by less than one more sample per pixel of a region
    # (allocate's counts are integers; which region's next step does not fit depends on the
    # measured costs).
    assert 0 <= 10 * W * H - rendered < max(r["pixels"] for r in res.regions)
    assert res.metadata["nonfinite_samples"] == 0


@pytest.mark.parametrize("where", ["device", "host"])
def test_rounds_refine_per_pixel_counts_and_keep_every_pixel_a_full_render(scene, ds, where,
                                                                           monkeypatch):
    """(The plan's decisions use measured seconds per sample, so two runs may differ in
    their counts: each run is checked against full renders, on the device's sums and on
    the host's, pass after pass of 3 samples.)"""
    if where == "host":
        rds = host_only_device_scene(scene, monkeypatch)
    else:
        rds = ds
    res = render_selective(scene, refined_plan(), seed=6, device_scene=rds, pass_size=3)
    assert all((r.sums_kernel is None) == (where == "host") for r in rds._renderers.values())
    rounds = res.metadata["refinement"]
    assert [r["round"] for r in rounds] == [2, 3] and all(r["samples"] > 0 for r in rounds)
    assert all(r["smooth"] == 1 for r in rounds)
    counts = res.samples
    est = {r["id"]: r["estimator"] for r in res.regions}
    # Later rounds give pixels of one region different counts; each pixel is still the same
    # pixel of a full render with its region's estimator and its own count.
    assert any(r["spp_min"] < r["spp_max"] for r in res.regions)
    for rec in res.regions:
        inside = res.region == rec["id"]
        assert counts[inside].min() == rec["spp_min"] >= rec["spp"]   # never fewer
        for n in np.unique(counts[inside]):
            assert_pixels_equal(res, full(scene, ds, RenderOptions(est[rec["id"]]), int(n), 6),
                                inside & (counts == n))
    # The budget holds across rounds, every rendered sample counted once.
    rendered = res.metadata["rendered_samples"]
    assert rendered <= 24 * W * H and rendered >= 0.97 * 24 * W * H
    assert res.metadata["samples"] == counts.sum()
    # More samples where the first round's estimate of the error was higher.
    first = [r["spp"] for r in sorted(res.regions, key=lambda r: r["id"])]
    assert first[0] <= first[1] <= first[2]


@pytest.mark.parametrize("rounds", [1, 2])
def test_floor_share_keeps_every_auto_pixel_above_its_share_of_the_budget(scene, ds, rounds):
    starved = render_selective(scene, refined_plan(32, 0.0, rounds), seed=7, device_scene=ds)
    floor = render_selective(scene, refined_plan(32, 0.5, rounds), seed=7, device_scene=ds)
    # Without a floor the lowest-error pixels keep the pilot's 4; with half the budget as
    # the floor every pixel has at least 16, and the budget still holds.
    assert starved.samples.min() < 16 and floor.samples.min() >= 16
    for res in (starved, floor):
        assert res.metadata["rendered_samples"] <= 32 * W * H


def test_adaptive_pixels_equal_full_renders_at_their_final_spp(scene, ds):
    target = 0.12
    res = render_adaptive(scene, target, "power", seed=4, pilot_spp=4, max_spp=32,
                          device_scene=ds)
    levels = res.metadata["adaptive"]["levels"]
    assert levels == [4, 8, 16, 32]
    assert np.array_equal(res.samples, np.take(levels, res.region))
    assert len(np.unique(res.samples)) > 1      # some pixels stopped early, some did not
    for li, n in enumerate(levels):
        m = res.region == li
        if m.any():
            assert_pixels_equal(res, full(scene, ds, RenderOptions("power"), n, 4), m)
    # A pixel stops only when the error estimate (its neighbourhood's worst) is at the target,
    # and its own statistics do not change afterwards.
    early = res.samples < 32
    assert np.all(np.sqrt(relative_variance(res.mean, res.variance))[early] <= target)
    err = relative_error(res.mean, res.variance, dilate=1)
    assert res.metadata["adaptive"]["converged_fraction"] == float((err <= target).mean())


def test_should_stop_gives_a_partial_render(scene, ds):
    calls = []
    res = render_selective(scene, three_regions(), seed=9, device_scene=ds, pass_size=2,
                           should_stop=lambda: calls.append(1) or len(calls) >= 2)
    assert res.partial and res.metadata["samples"] < sum(r["pixels"] * r["spp_requested"]
                                                         for r in res.regions)


# ---- command line ------------------------------------------------------------------------

def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "manylights", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def small_cornell(tmp_path):
    text = CORNELL.read_text().replace('name="width" value="256"', f'name="width" value="{W}"')
    text = text.replace('name="height" value="256"', f'name="height" value="{H}"')
    p = tmp_path / "small.xml"
    p.write_text(text)
    return p


def test_cli_regions_writes_region_channel_metadata_and_overlay(tmp_path, scene, ds):
    out = tmp_path / "fov.exr"
    r = run("render", small_cornell(tmp_path), "--regions", PLANS / "foveated.toml", "--seed", 5,
            "-o", out, "--png-overlay", "--quiet")
    assert r.returncode == 0, r.stderr
    channels, meta = read_exr(out)
    plan_spp = {0: 64, 1: 16, 2: 8, 3: 4}
    region = channels["region"].astype(int)
    assert set(np.unique(region)) == set(plan_spp)
    assert np.array_equal(channels["samples"], np.vectorize(plan_spp.get)(region))
    for rid, spp in plan_spp.items():
        assert meta[f"manylights:region.{rid}.estimator"] == "power"
        assert meta[f"manylights:region.{rid}.spp"] == spp
        assert meta[f"manylights:region.{rid}.integrator"] == "direct"
        assert meta[f"manylights:region.{rid}.samples"] == spp * (region == rid).sum()
        assert meta[f"manylights:region.{rid}.kernel_seconds"] > 0
    # The fovea equals a full 64-spp render (float32 in the EXR).
    ref = full(scene, ds, RenderOptions("power"), 64, 5)
    fovea = region == 0
    assert np.array_equal(channels["R"][fovea], ref.mean[..., 0][fovea].astype(np.float32))
    rec = json.loads((tmp_path / "fov.json").read_text())
    assert [x["id"] for x in rec["regions"]] == [0, 1, 2, 3]
    assert all("seconds" in x and "samples" in x for x in rec["regions"])
    # Borders are drawn in yellow on the preview.
    import OpenImageIO as oiio
    png = oiio.ImageInput.open(str(tmp_path / "fov.png"))
    px = png.read_image(oiio.UINT8)
    png.close()
    from manylights.selective.maps import region_borders
    b = region_borders(region)
    assert np.all(px[b] == [255, 255, 0])


@pytest.mark.parametrize("plan_text, key", [
    ("[region.0]\nestimator = \"fastest\"\n", "region.0.estimator"),
    ("[map]\nmask = \"mask.png\"\n[region.0]\n", "map.mask"),
    ("[map]\nbackground = 3\n[[map.shape]]\ntype = \"rect\"\nmin = [0, 0]\nmax = [1, 1]\n"
     "id = 0\n[region.0]\n", "map.background"),
])
def test_cli_bad_plans_are_one_line_exit_2(tmp_path, plan_text, key):
    from test_regions import write_image
    write_image(tmp_path / "mask.png", np.zeros((10, 10), np.uint8))   # wrong size
    plan = tmp_path / "plan.toml"
    plan.write_text(plan_text)
    out = tmp_path / "out.exr"
    r = run("render", small_cornell(tmp_path), "--regions", plan, "-o", out, "--quiet")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"manylights: error: {plan}: {key}: "), r.stderr
    assert "Traceback" not in r.stderr and not out.exists()
