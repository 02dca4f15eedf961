"""Every light sampler, on the device, at random shading points (as pbrt-v4 and Mitsuba 3 test
theirs): sampled light frequencies against the pmf by a chi-square test (cells pooled below
5 expected, Sidak-corrected); the pmf `sample` returns equals pmf(point, light); the pmf sums
to 1; a light that can contribute never has pmf 0; a light with pmf 0 is never returned."""

import numpy as np
import pytest

from manylights.lights import registry as estimators
from manylights.analysis.stats import chi2_test, sidak_alpha
from manylights.scene.model import (LIGHT_PARALLELOGRAM, LIGHT_POINT, LIGHT_TRIANGLE, Lights, Scene,
                              Sensor)

from samplers import SamplerHarness

SAMPLERS = sorted(n for n, e in estimators.REGISTRY.items() if e.selects_one)
# Samplers whose pmf depends on the point: they must not return a light that cannot contribute.
POINT_EXACT = {"contribution", "contribution-cdf"}
SAMPLES = 1 << 17
ALPHA = 0.01


def random_lights(rng, n=60):
    kind = rng.choice([LIGHT_PARALLELOGRAM, LIGHT_TRIANGLE, LIGHT_POINT], n, p=[0.4, 0.4, 0.2])
    p = rng.uniform(-2, 2, (n, 3))
    e1 = rng.normal(0, 0.3, (n, 3))
    e2 = rng.normal(0, 0.3, (n, 3))
    point = kind == LIGHT_POINT
    e1[point] = 0
    e2[point] = 0
    # Power over three decades, a few lights of zero power, colours that differ by channel.
    emission = 10 ** rng.uniform(-1.5, 1.5, (n, 1)) * rng.uniform(0.3, 1.0, (n, 3))
    emission[:3] = 0.0
    return Lights(kind.astype(np.int32), p, e1, e2, emission)


def light_scene(lights):
    return Scene(path=None, sensor=Sensor(np.eye(4), 40.0, "x", 4, 4, 1), lights=lights)


def random_points(rng, k=6):
    p = rng.uniform(-1.5, 1.5, (k, 3))
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    albedo = rng.uniform(0.2, 0.9, (k, 3))
    return np.concatenate([p, n, albedo], axis=1)


def can_contribute(lights, point):
    """Exact geometry: in front of an area light's emitting side with part of it above the
    horizon, or a point light above the horizon; and non-zero emission."""
    x, n = point[:3], point[3:6]
    out = np.zeros(len(lights), bool)
    for i in range(len(lights)):
        if not np.any(lights.emission[i] > 0):
            continue
        p, e1, e2 = lights.p[i], lights.e1[i], lights.e2[i]
        if lights.type[i] == LIGHT_POINT:
            out[i] = np.dot(n, p - x) > 0
            continue
        verts = [p, p + e1, p + e2] + ([p + e1 + e2] if lights.type[i] == LIGHT_PARALLELOGRAM else [])
        front = np.dot(lights.normal[i], x - p) > 0
        out[i] = front and any(np.dot(n, v - x) > 0 for v in verts)
    return out


def many_lights(rng, n=300, decades=4.0):
    """Small squares facing down above a floor, powers over `decades` (as `generate`)."""
    c = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(0.5, 2.5, n), rng.uniform(-3, 3, n)])
    s = 0.05
    p = c - np.array([s / 2, 0, s / 2])
    e1 = np.tile([s, 0.0, 0.0], (n, 1))   # cross(e1, e2) = -y: facing down
    e2 = np.tile([0.0, 0.0, s], (n, 1))
    emission = 10 ** rng.uniform(0, decades, (n, 1)) * rng.uniform(0.6, 1.0, (n, 3))
    emission[:3] = 0.0
    return Lights(np.full(n, LIGHT_PARALLELOGRAM, np.int32), p, e1, e2, emission)


def floor_points(rng, k=3):
    p = np.column_stack([rng.uniform(-2, 2, k), np.zeros(k), rng.uniform(-2, 2, k)])
    n = np.tile([0.0, 1.0, 0.0], (k, 1))
    return np.concatenate([p, n, rng.uniform(0.2, 0.9, (k, 3))], axis=1)


@pytest.fixture(scope="module", params=["mixed-60", "floor-300", "floor-1000-equal"])
def setup(request):
    """Two light sets: 60 lights of every type in every orientation, around random shading
    points; 300 small lights over four decades of power above floor points (enough lights
    and spread to test precision); 1000 lights of equal power (a reservoir that spends one
    uniform on every decision ran out of bits here, choosing the last lights ~30 % too
    rarely)."""
    rng = np.random.default_rng(2024)
    if request.param == "mixed-60":
        return light_scene(random_lights(rng)), random_points(rng)
    if request.param == "floor-300":
        return light_scene(many_lights(rng)), floor_points(rng)
    return light_scene(many_lights(rng, 1000, decades=0.0)), floor_points(rng, 1)


@pytest.mark.parametrize("name", SAMPLERS)
def test_sampler_matches_its_pmf(ctx_factory, setup, name):
    scene, points = setup
    h = SamplerHarness(ctx_factory(), scene, name)
    samples = SAMPLES if len(scene.lights) < 1000 else SAMPLES // 2
    chosen, pmf_sampled = h.sample(points, samples)
    pmf = h.pmfs(points)
    n = len(scene.lights)
    alpha = sidak_alpha(ALPHA, len(points))
    for k in range(len(points)):
        c, ps, p = chosen[k], pmf_sampled[k], pmf[k]
        contributes = can_contribute(scene.lights, points[k])
        assert contributes.sum() >= 5  # the point sees lights: the test tests something
        # pmf sums to 1 (whenever any light can contribute) and is a probability.
        assert np.all(p >= 0)
        if contributes.any():
            assert abs(p.astype(np.float64).sum() - 1.0) < 1e-5, p.sum()
        # A light that can contribute is never given pmf 0 (else the estimator is biased).
        assert np.all(p[contributes] > 0), np.flatnonzero(contributes & (p == 0))
        if name in POINT_EXACT:
            assert np.all(p[~contributes] == 0)
        # "No light" comes with pmf 0 and only when nothing can be chosen.
        none = c == -1
        assert np.all(ps[none] == 0)
        assert not none.any() or p.sum() == 0
        # sample's pmf is pmf(point, light), bit for bit.
        assert np.array_equal(ps[~none], p[c[~none]])
        # Frequencies against the pmf; a light with pmf 0 is never returned.
        counts = np.bincount(c[~none], minlength=n)
        res = chi2_test(counts, samples * p.astype(np.float64))
        assert res.zero_pdf_hits == 0
        assert res.passed(alpha), (k, res)


@pytest.mark.parametrize("name", SAMPLERS)
def test_zero_power_lights_are_never_chosen(ctx_factory, setup, name):
    scene, points = setup
    if name == "uniform":
        pytest.skip("uniform gives every light 1/N by definition")
    h = SamplerHarness(ctx_factory(), scene, name)
    chosen, _ = h.sample(points, 1 << 14)
    assert not np.isin(chosen, [0, 1, 2]).any()
    assert np.all(h.pmfs(points)[:, :3] == 0)


def test_chi2_harness_detects_a_wrong_pmf(ctx_factory):
    """The frequency test has power: power-proportional samples tested against a pmf
    perturbed by 5 % on a few lights fail."""
    rng = np.random.default_rng(2024)
    scene, points = light_scene(random_lights(rng)), random_points(rng)
    h = SamplerHarness(ctx_factory(), scene, "power")
    chosen, _ = h.sample(points[:1], SAMPLES)
    p = h.pmfs(points[:1])[0].astype(np.float64)
    big = np.argsort(p)[-5:]
    q = p.copy()
    q[big[:2]] *= 1.05
    q[big[2:]] *= 1 - 0.05 * p[big[:2]].sum() / p[big[2:]].sum()
    counts = np.bincount(chosen[0], minlength=len(p))
    assert chi2_test(counts, SAMPLES * p).passed(ALPHA)
    assert not chi2_test(counts, SAMPLES * q).passed(ALPHA)
