"""Cross-check against an independent renderer: Mitsuba 3 (scalar_rgb, `direct` integrator)
renders scenes/cornell-36.xml and tests/data/floor-quads-points.xml (parallelogram and point
lights), and our images must agree with it under per-tile and whole-image Z-tests
(image_agreement.py), as Mitsuba 3 tests its own renders. On the floor scene Mitsuba's image
must also match the closed form (analytic_floor.py): the exact image is then confirmed by a
renderer that shares no code with ours.

Mitsuba's `moment` integrator gives per-pixel first and second moments of its samples, in
CIE XYZ; our samples are converted to XYZ with the same matrix so both sides' variances of
the mean are exact per-pixel estimates.

Power (whole image: the relative standard error of the difference, under a bound the test
asserts, and the bias detected with probability 0.9 at critical |z| 3.14 + 1.28; measured at
the seeds below): cornell-36 with emitters hidden from the camera (their pixel-footprint noise
is 1.4 % at 64 spp, the same in both renderers) 0.23 % (bound 0.25 %), a 1.0 % bias; the
floor scene 0.12 % (bound 0.15 %), a 0.54 % bias, both against ours and against the closed
form."""

from pathlib import Path

import numpy as np
import pytest

from manylights.renderer.accumulate import Accumulator
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import Renderer
from manylights.scene.mitsuba_xml import load_scene

from analytic_floor import SCENE as FLOOR, analytic_image
from image_agreement import compare

mi = pytest.importorskip("mitsuba")

pytestmark = [pytest.mark.mitsuba, pytest.mark.slow]

CORNELL = Path(__file__).resolve().parents[2] / "scenes" / "cornell-36.xml"
# Linear sRGB (D65) to XYZ, as Mitsuba's srgb_to_xyz; the test checks it on Mitsuba's own image.
SRGB_TO_XYZ = np.array([[0.412453, 0.357580, 0.180423],
                        [0.212671, 0.715160, 0.072169],
                        [0.019334, 0.119193, 0.950227]])


def mitsuba_moments(path, spp, seed, hide_emitters=False):
    mi.set_variant("scalar_rgb")
    scene = mi.load_file(str(path))
    integrator = mi.load_dict({"type": "moment",
                               "nested": {"type": "direct", "hide_emitters": hide_emitters}})
    img = np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed), np.float64)
    rgb, m1, m2 = img[..., 0:3], img[..., 3:6], img[..., 6:9]
    # The matrix above is the one Mitsuba used: its RGB and XYZ images agree through it.
    np.testing.assert_allclose(rgb @ SRGB_TO_XYZ.T, m1, rtol=1e-3, atol=1e-4)
    var_of_mean = np.maximum(m2 - m1 * m1, 0.0) / (spp - 1)
    return m1, var_of_mean


def our_moments(path, options, spp, seed, hide_emitters=False):
    scene = load_scene(path)
    scene.hide_emitters = hide_emitters
    r = Renderer(scene, options)
    acc = Accumulator(r.num_pixels)
    done = 0
    while done < spp:
        k = min(16, spp - done)
        samples = r.run_pass(seed, done, k).samples.astype(np.float64)
        acc.add(samples @ SRGB_TO_XYZ.T)
        done += k
    assert acc.nonfinite == 0
    shape = (scene.sensor.height, scene.sensor.width, 3)
    return acc.mean().reshape(shape), acc.variance_of_mean().reshape(shape)


def test_cornell_36_agrees_with_mitsuba():
    m_mean, m_var = mitsuba_moments(CORNELL, 64, seed=11, hide_emitters=True)
    o_mean, o_var = our_moments(CORNELL, RenderOptions("uniform"), 64, seed=12,
                                hide_emitters=True)
    assert m_mean.shape == o_mean.shape
    res = compare(o_mean, o_var, m_mean, m_var, tile=8, alpha=0.01)
    assert res.passed, str(res)
    assert res.rel_se.max() < 0.0025, str(res)


def test_parallelograms_and_points_agree_with_mitsuba_and_the_closed_form():
    m_mean, m_var = mitsuba_moments(FLOOR, 256, seed=11)
    # `all`: our side's noise is a tenth of Mitsuba's, so the test resolves what Mitsuba does.
    o_mean, o_var = our_moments(FLOOR, RenderOptions("all"), 64, seed=12)
    exact = analytic_image(load_scene(FLOOR)) @ SRGB_TO_XYZ.T
    for what, res in (("ours against Mitsuba", compare(o_mean, o_var, m_mean, m_var)),
                      ("Mitsuba against the closed form", compare(m_mean, m_var, exact))):
        assert res.passed, f"{what}: {res}"
        assert res.rel_se.max() < 0.0015, f"{what}: {res}"
