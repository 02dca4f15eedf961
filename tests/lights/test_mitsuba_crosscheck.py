"""Cross-check against an independent renderer: Mitsuba 3 (scalar_rgb, `direct` integrator)
renders scenes/cornell-36.xml, and our image must agree with it under Sidak-corrected per-tile
Z-tests, as Mitsuba 3 tests its own renders.

Mitsuba's `moment` integrator gives per-pixel first and second moments of its samples, in
CIE XYZ; our samples are converted to XYZ with the same matrix so both sides' variances of
the mean are exact per-pixel estimates."""

from pathlib import Path

import numpy as np
import pytest

from manylights.renderer.accumulate import Accumulator
from manylights.analysis.stats import normal_sf, sidak_alpha, tile_z_test
from manylights.renderer.passes import Renderer
from manylights.scene.mitsuba_xml import load_scene

mi = pytest.importorskip("mitsuba")

pytestmark = [pytest.mark.mitsuba, pytest.mark.slow]

CORNELL = Path(__file__).resolve().parents[2] / "scenes" / "cornell-36.xml"
# Linear sRGB (D65) to XYZ, as Mitsuba's srgb_to_xyz; the test checks it on Mitsuba's own image.
SRGB_TO_XYZ = np.array([[0.412453, 0.357580, 0.180423],
                        [0.212671, 0.715160, 0.072169],
                        [0.019334, 0.119193, 0.950227]])
SPP = 64


def mitsuba_moments(spp, seed):
    mi.set_variant("scalar_rgb")
    scene = mi.load_file(str(CORNELL))
    integrator = mi.load_dict({"type": "moment", "nested": {"type": "direct"}})
    img = np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed), np.float64)
    rgb, m1, m2 = img[..., 0:3], img[..., 3:6], img[..., 6:9]
    # The matrix above is the one Mitsuba used: its RGB and XYZ images agree through it.
    np.testing.assert_allclose(rgb @ SRGB_TO_XYZ.T, m1, rtol=1e-3, atol=1e-4)
    var_of_mean = np.maximum(m2 - m1 * m1, 0.0) / (spp - 1)
    return m1, var_of_mean


def our_moments(spp, seed):
    scene = load_scene(CORNELL)
    r = Renderer(scene, "uniform")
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
    m_mean, m_var = mitsuba_moments(SPP, seed=11)
    o_mean, o_var = our_moments(SPP, seed=12)
    assert m_mean.shape == o_mean.shape
    res = tile_z_test(o_mean, o_var, m_mean, m_var, tile=8, alpha=0.01)
    assert res.passed, f"{res.failures} of {res.num_tests} tiles differ, worst |z| {res.worst():.2f}"
    # The whole image, per channel: a far more sensitive test of the mean.
    n = o_mean.shape[0] * o_mean.shape[1]
    z = (o_mean.mean((0, 1)) - m_mean.mean((0, 1))) / np.sqrt((o_var.sum((0, 1)) + m_var.sum((0, 1))) / n**2)
    assert np.all(2 * normal_sf(np.abs(z)) > sidak_alpha(0.01, 3)), z
