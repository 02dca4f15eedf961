"""Adding an estimator touches its .cl file and one registry row, nothing else: a toy `nearest`
light sampler (tests/data/nearest_light.cl: the nearest light with probability 1/2, else a
uniform one) is registered here at run time, with its source given by path, and then renders
through the ordinary program loader, Renderer and pass loop.

An estimator of the package touches cl/lights/<name>.cl, one `register(Estimator(...))` row
in driver/lights/registry.py, and its tests; this one, kept outside the package, touches
tests/data/nearest_light.cl and this file.

It is a valid light sampler (sample's pmf is pmf(light), bit for bit; the pmf sums to 1;
frequencies match it by a chi-square test) and unbiased: its image mean agrees with `all`'s by
a Z-test. The Z-test's power is stated and asserted: at |z| < 3.29 (two-sided level 0.001),
a relative bias of 2.5 % of the image mean is detected with probability at least 0.99
(z 3.29 + 2.33) when the difference's relative standard error is at most 2.5 % / 5.62; and
the same sampler with NEAREST_SHARE = 1 (the nearest light only: the others, which light the
floor too, get pmf 0) fails it. Light sampling alone (MIS off) is tested: with MIS, BSDF
samples would reach the lights a sampler misses, and hide its bias.
"""

from pathlib import Path

import numpy as np
import pytest

from manylights.analysis.stats import chi2_test, sidak_alpha
from manylights.lights import registry
from manylights.lights.registry import Estimator
from manylights.renderer.loop import render
from manylights.renderer.options import RenderOptions
from manylights.scene.mitsuba_xml import load_scene
from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_POINT, Lights, Scene, Sensor

from samplers import SamplerHarness

ROOT = Path(__file__).resolve().parents[2]
SOURCE = ROOT / "tests" / "data" / "nearest_light.cl"

Z_CRITICAL = 3.29            # two-sided level 0.001
Z_POWER = 2.33               # one-sided 0.99
DETECTED_BIAS = 0.025        # relative to the image mean
MAX_REL_SE = DETECTED_BIAS / (Z_CRITICAL + Z_POWER)


def nearest_row(name: str, share: str) -> Estimator:
    """The toy's one registry row: its source by path, its share as a define."""
    return Estimator(name, str(SOURCE), True, "toy: the nearest light, or a uniform one",
                     cost="O(N)", defines=(f"NEAREST_SHARE={share}",),
                     relative_cost=lambda n, o: o.shadow_rays + n // 8)


@pytest.fixture
def nearest(monkeypatch):
    """`nearest` (share 1/2) and the biased control `nearest-only` (share 1), registered for
    one test."""
    for row in (nearest_row("nearest", "0.5f"), nearest_row("nearest-only", "1.0f")):
        monkeypatch.setitem(registry.REGISTRY, row.name, row)
    return "nearest"


def test_nearest_is_a_light_sampler(ctx_factory, nearest):
    rng = np.random.default_rng(7)
    n = 40
    kind = np.where(rng.random(n) < 0.25, LIGHT_POINT, LIGHT_PARALLELOGRAM).astype(np.int32)
    e1 = rng.normal(0, 0.3, (n, 3)) * (kind != LIGHT_POINT)[:, None]
    e2 = rng.normal(0, 0.3, (n, 3)) * (kind != LIGHT_POINT)[:, None]
    lights = Lights(kind, rng.uniform(-2, 2, (n, 3)), e1, e2, rng.uniform(0.1, 2.0, (n, 3)))
    scene = Scene(path=None, sensor=Sensor(np.eye(4), 40.0, "x", 4, 4, 1), lights=lights)
    points = np.concatenate([rng.uniform(-1.5, 1.5, (4, 3)), np.tile([0.0, 1.0, 0.0], (4, 1)),
                             np.full((4, 3), 0.5)], axis=1)
    h = SamplerHarness(ctx_factory(), scene, nearest)
    samples = 1 << 16
    chosen, pmf_sampled = h.sample(points, samples)
    pmf = h.pmfs(points).astype(np.float64)
    alpha = sidak_alpha(0.01, len(points))
    for k in range(len(points)):
        assert abs(pmf[k].sum() - 1.0) < 1e-5
        assert np.all(pmf[k] >= 0.5 / n * (1 - 1e-6))     # every light: the uniform half
        assert pmf[k].max() > 0.5                           # and the nearest one the rest
        assert np.all(chosen[k] >= 0)
        assert np.array_equal(pmf_sampled[k], pmf[k][chosen[k]].astype(np.float32))
        res = chi2_test(np.bincount(chosen[k], minlength=n), samples * pmf[k])
        assert res.zero_pdf_hits == 0 and res.passed(alpha), (k, res)


def image_mean(result):
    """The image's mean over pixels and channels, and its standard error (pixels are
    independent: the variances of their means add)."""
    m = result.mean
    return float(m.mean()), float(np.sqrt(result.variance.sum()) / m.size)


def z_against(reference, result):
    (m0, s0), (m1, s1) = image_mean(reference), image_mean(result)
    se = np.hypot(s0, s1)
    return (m1 - m0) / se, se / m0


def test_nearest_renders_unbiased(nearest):
    scene = load_scene(ROOT / "scenes" / "cornell-36.xml")
    scene.sensor.width = scene.sensor.height = 32
    # A pixel that sees a light directly is estimator-independent noise.
    scene.hide_emitters = True
    ref = render(scene, RenderOptions(estimator="all", mis=False), spp=16, seed=1)
    res = render(scene, RenderOptions(estimator=nearest, mis=False), spp=512, seed=2)
    assert res.metadata["estimator"] == nearest and res.metadata["nonfinite_samples"] == 0
    z, rel_se = z_against(ref, res)
    assert rel_se <= MAX_REL_SE, (rel_se, MAX_REL_SE)     # the power stated above
    assert abs(z) < Z_CRITICAL, z
    # The same test rejects the biased control.
    biased = render(scene, RenderOptions(estimator="nearest-only", mis=False), spp=16, seed=2)
    z_biased, _ = z_against(ref, biased)
    assert abs(z_biased) > Z_CRITICAL, z_biased
