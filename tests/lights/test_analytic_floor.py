"""Parallelogram and point lights over a floor (tests/data/floor-quads-points.xml), rendered
by every estimator against the scene's closed form (analytic_floor.py) and against `all`.

The image is exact, so a render's whole-image z-score has only its own noise. Each estimator
gets the samples that bring its whole image's relative standard error under 0.15 % (asserted;
measured at seed 7: 0.11 to 0.14 %, `all` 0.012 %), so a bias of 0.7 % is detected with
probability 0.9 (whole-image critical |z| 3.14 at level 0.005 over three channels, plus 1.28;
`all`: 0.05 %). Per 8 x 8 tile the median relative standard error is 0.4 to 0.8 % (`all`
0.07 %), so a tile detects a local bias of 2 to 5 % (critical |z| 4.14). `all` with MIS on
(BSDF samples hit the parallelograms) and off."""

import numpy as np
import pytest

from manylights.renderer.loop import render
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.scene.mitsuba_xml import load_scene

from analytic_floor import SCENE, analytic_image, polygon_form_factor
from image_agreement import compare

ALPHA = 0.01
MAX_REL_SE = 0.0015
ESTIMATORS = {"uniform": (RenderOptions("uniform"), 256),
              "power": (RenderOptions("power"), 256),
              "contribution": (RenderOptions("contribution"), 64),
              "contribution-cdf": (RenderOptions("contribution-cdf"), 64),
              "tree": (RenderOptions("tree"), 256),
              "ris-power": (RenderOptions("ris", ris_source="power", candidates=8), 64),
              "ris-tree": (RenderOptions("ris", ris_source="tree", candidates=4), 128)}


@pytest.fixture(scope="module")
def floor():
    scene = load_scene(SCENE)
    ds = DeviceScene(scene)
    ref = render(scene, spp=64, seed=100, renderer=Renderer(scene, RenderOptions("all"),
                                                            device_scene=ds))
    return scene, ds, analytic_image(scene), ref


def _render(floor, options, spp, seed):
    scene, ds, _, _ = floor
    r = render(scene, spp=spp, seed=seed, renderer=Renderer(scene, options, device_scene=ds))
    assert r.metadata["nonfinite_samples"] == 0
    return r


def test_scene_has_both_light_types():
    lights = load_scene(SCENE).lights
    assert sorted(lights.type.tolist()) == [0, 0, 2, 2]   # two parallelograms, two points
    assert abs(lights.e1[1][2]) > 0.1                     # one turned off the axes


def test_lambert_formula_matches_quadrature():
    """The closed form against a midpoint rule of cos cos / d^2 over a parallelogram."""
    p, e1, e2 = np.array([0.2, 1.5, -0.3]), np.array([0.5, 0.0, 0.3]), np.array([-0.2, 0.0, 0.4])
    n_light = np.cross(e1, e2) / np.linalg.norm(np.cross(e1, e2))
    assert n_light[1] < 0
    x = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, -0.5], [-2.0, 0.0, 1.0]])
    k = 600
    a, b = np.meshgrid((np.arange(k) + 0.5) / k, (np.arange(k) + 0.5) / k, indexing="ij")
    y = p + a.reshape(-1, 1) * e1 + b.reshape(-1, 1) * e2
    area = np.linalg.norm(np.cross(e1, e2))
    for xi in x:
        v = y - xi
        d2 = (v * v).sum(1)
        integrand = v[:, 1] * (-(v @ n_light)) / d2**2      # cos_x cos_l / d^2
        quad = integrand.mean() * area                     # irradiance for radiance 1
        corners = np.array([p, p + e1, p + e1 + e2, p + e2])
        assert polygon_form_factor(xi[None], corners)[0] == pytest.approx(quad, rel=1e-5)


def test_footprint_quadrature_converged():
    scene = load_scene(SCENE)
    np.testing.assert_allclose(analytic_image(scene, 6), analytic_image(scene, 8), rtol=1e-7)


@pytest.mark.parametrize("mis", [True, False], ids=["mis", "no-mis"])
def test_all_matches_the_closed_form(floor, mis):
    r = _render(floor, RenderOptions("all", mis=mis), 64, 7)
    res = compare(r.mean, r.variance, floor[2], None, tile=8, alpha=ALPHA)
    assert res.passed, str(res)
    assert res.rel_se.max() < 0.0002, str(res)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_estimator_matches_the_closed_form_and_all(floor, name):
    options, spp = ESTIMATORS[name]
    r = _render(floor, options, spp, 7)
    exact = compare(r.mean, r.variance, floor[2], None, tile=8, alpha=ALPHA)
    assert exact.passed, f"against the closed form: {exact}"
    assert exact.rel_se.max() <= MAX_REL_SE, str(exact)
    ref = floor[3]
    against_all = compare(r.mean, r.variance, ref.mean, ref.variance, tile=8, alpha=ALPHA)
    assert against_all.passed, f"against all: {against_all}"
