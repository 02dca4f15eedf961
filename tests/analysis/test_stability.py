"""Stiff and extreme cases (analysis/stability.py): no NaN or Inf, no bias against `all`.

A fast subset of `manylights stability`: small films, every estimator of the registry. The
cases that found kernel bugs keep a test each, with what they found."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from manylights.analysis import stability as st
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.renderer.loop import render

FAST = ("one-light", "decades-12", "zero-power", "grazing", "far-coordinates")
W, H, SPP, REF_SPP = 24, 18, 16, 32
# Every (case, estimator, channel) below is one test of the family.
NUM_TESTS = len(FAST) * (len(st.estimator_names()) - 1) * st.CHANNELS
BOUND = st.z_bound(NUM_TESTS)


@pytest.mark.parametrize("name", FAST)
def test_extreme_case_is_finite_and_unbiased(name):
    case = next(c for c in st.CASES if c.name == name)
    rows = st.run_case(case, quick=True, width=W, height=H, spp=SPP, ref_spp=REF_SPP)
    assert {r.estimator for r in rows} == set(st.estimator_names())
    for r in rows:
        assert r.nonfinite == 0, (r.case, r.estimator, r.nonfinite)
        assert abs(r.z) < BOUND, (r.case, r.estimator, r.z, BOUND)
        assert math.isfinite(r.relmse)
    ref = next(r for r in rows if r.estimator == st.REFERENCE)
    assert ref.mean > 0


def test_z_bound_is_sidak():
    assert st.z_bound(1, 0.05) == pytest.approx(1.959964, abs=1e-5)
    assert st.z_bound(100, 0.01) > st.z_bound(10, 0.01) > st.z_bound(1, 0.01)


def test_whole_image_z_per_channel():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(10, 10, 3))
    v = np.full((10, 10, 3), 1.0)
    z = st.whole_image_z(m, v, np.zeros_like(m), np.zeros_like(v))
    per = m.sum(axis=(0, 1)) / 10.0
    assert z == pytest.approx(per[np.argmax(np.abs(per))])
    assert st.whole_image_z(np.zeros((2, 2, 3)), np.zeros((2, 2, 3)),
                            np.zeros((2, 2, 3)), np.zeros((2, 2, 3))) == 0.0


def test_stability_command_quick_subset(tmp_path):
    res = subprocess.run([sys.executable, "-m", "manylights", "stability", "--quick", "-q",
                          "--cases", "one-light,grazing", "-o", tmp_path / "st"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    data = json.loads((tmp_path / "st" / "stability.json").read_text())
    assert data["failures"] == []
    assert len(data["rows"]) == 2 * len(st.estimator_names())
    md = (tmp_path / "st" / "stability.md").read_text()
    assert "| one-light | tree |" in md and "| grazing | all |" in md


def test_stability_command_unknown_case(tmp_path):
    res = subprocess.run([sys.executable, "-m", "manylights", "stability", "--cases", "nope",
                          "-o", tmp_path / "st"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "unknown case" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "st").exists()


# --- what the study found (kernel bugs, each fixed; the tests keep them fixed) ---------------

def _lights_on_floor_scene():
    s = st.base_scene(W, H, 4)
    rng = np.random.default_rng(14)
    n = 40
    c = np.column_stack([rng.uniform(-3, 3, n), np.zeros(n), rng.uniform(-3, 3, n)])
    st.add_quad_lights(s, *st._down_quads(c, 0.4), st._grey(np.full(n, 5.0)))
    return st.add_quad_lights(s, *st._down_quads([[0.0, 3.0, 0.0]], 0.5), st._grey([10.0]))


# Found by the stability study (fixed): lights lying in the receiver's plane (floor at y = 0,
# lights facing down at y = 0) gave NaN samples with `all` (415 of 16 spp x 432 px, seed 2) and
# `tree` (1) with MIS on, none with --mis off: the light pdf of a point seen edge-on is huge
# and integrators/nee.cl power_heuristic squares pmf * pdf, inf / inf = NaN once it passes 1.8e19 (rarer with
# a smaller pmf: uniform and power 1 each at 48x36, 32 spp, in the full study)
def test_lights_coplanar_with_the_floor_give_no_nonfinite_samples():
    scene = _lights_on_floor_scene()
    ds = DeviceScene(scene)
    bad = {}
    for name in ("all", "tree"):
        r = render(scene, spp=16, seed=2, renderer=Renderer(scene, name, device_scene=ds))
        bad[name] = r.metadata["nonfinite_samples"]
    assert bad == {"all": 0, "tree": 0}


# Found by the stability study (fixed): lights of side 1e-6 (radiance 3.2e11): `contribution`
# and `contribution-cdf` were biased low (image mean 0.043 and 0.048 against 0.094 for `all`,
# worst-channel Z -17 and -6.5 at 16 spp); uniform and power agree with `all`
def test_tiny_lights_contribution_unbiased():
    s = st.base_scene(W, H, 4)
    rng = np.random.default_rng(15)
    n = 50
    c = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(0.5, 2.0, n), rng.uniform(-3, 3, n)])
    st.add_quad_lights(s, *st._down_quads(c, 1e-6), st._grey(np.full(n, 1.0 / (math.pi * 1e-12))))
    ds = DeviceScene(s)
    ref = render(s, spp=16, seed=1, renderer=Renderer(s, "all", device_scene=ds))
    for name in ("contribution", "contribution-cdf"):
        r = render(s, spp=16, seed=2, renderer=Renderer(s, name, device_scene=ds))
        assert abs(st.whole_image_z(r.mean, r.variance, ref.mean, ref.variance)) < BOUND, name


# Found by the stability study (fixed): every light enclosed in a closed box (generate
# --occluded 1), yet `all` lit pixel (row 15, col 14) of a 24x18 film to 2.4e-7 at 16 spp,
# seed 1: a shadow ray leaked through a closed box (about 1 in 10^6 rays; `all` sends 100 per
# sample, the selecting estimators 1; the full study's 48x36 film shows it with uniform too,
# 2.3e-5). Fixed by watertight ray-triangle intersection (cl/accel/geometry.cl).
def _unoccluded_twin(occluded_scene):
    """The all-occluded case without its boxes: the same lights, floor and camera (the
    generator draws the enclosure choice whatever the share), as a positive control: a
    renderer that gave black everywhere would pass the exactly-zero tests."""
    from manylights.scene.generate import ManyLightsSpec, many_lights_xml
    from manylights.scene.mitsuba_xml import parse_scene_string
    text = many_lights_xml(ManyLightsSpec(lights=100, occluded=0.0, width=W, height=H, spp=4,
                                          seed=17))
    s = parse_scene_string(text, "<unoccluded twin>")
    s.hide_emitters = True
    a, b = occluded_scene.lights, s.lights
    assert all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("p", "e1", "e2", "emission"))
    assert s.num_triangles < occluded_scene.num_triangles
    return s


def _assert_lit(r, name):
    """The floor gets light: measured, every pixel that sees it (0.77 of the frame with
    `all`, 0.76 with `uniform` at 8 spp; the top rows look past the floor's edge)."""
    assert r.metadata["nonfinite_samples"] == 0
    lit = (r.mean.sum(axis=2) > 0).mean()
    assert lit > 0.7, (name, lit)


def test_all_occluded_image_is_exactly_zero_with_all():
    scene = st.case_all_occluded(W, H, 4, True)
    r = render(scene, "all", spp=16, seed=1)
    assert r.metadata["nonfinite_samples"] == 0
    assert np.all(r.mean == 0)
    _assert_lit(render(_unoccluded_twin(scene), "all", spp=16, seed=1), "all")


def test_all_occluded_image_is_exactly_zero_with_selecting_estimators():
    scene = st.case_all_occluded(W, H, 4, True)
    twin = _unoccluded_twin(scene)
    ds, ds_twin = DeviceScene(scene), DeviceScene(twin)
    for name in ("uniform", "power", "tree"):
        r = render(scene, spp=8, seed=1, renderer=Renderer(scene, name, device_scene=ds))
        assert r.metadata["nonfinite_samples"] == 0
        assert np.all(r.mean == 0), name
        _assert_lit(render(twin, spp=8, seed=1, renderer=Renderer(twin, name, device_scene=ds_twin)),
                    name)
