"""Area-light sampling on the device: the solid-angle pdf equals d^2 / (A cos theta_l), the
points are uniform over the light, and E[1/pdf] is the light's analytic solid angle."""

import math

import numpy as np
import pyopencl as cl
import pytest

from manylights.analysis.stats import chi2_test
from manylights.renderer.records import light_records
from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_POINT, LIGHT_TRIANGLE, Lights

from clprograms import build_test_program

KERNEL = """
kernel void sample(global const Light *lights, float3 x, uint seed,
                   global float *y_out, global float *pdf_out, global float *li_out,
                   global int *dropped_out)
{
    uint i = get_global_id(0);
    Rng r = rng_init(seed, 1u, i, 0u);
    LightSample ls = sample_light(&lights[0], x, rng_next2(&r));
    vstore3(x + ls.wi * ls.dist, i, y_out);
    pdf_out[i] = ls.pdf;
    vstore3(ls.Li, i, li_out);
    dropped_out[i] = ls.dropped;
}
"""
DEFINES = ("HAVE_LIGHT_PARALLELOGRAM", "HAVE_LIGHT_TRIANGLE", "HAVE_LIGHT_POINT")
FILES = ["types.cl", "rng.cl", "lights/point_on_light.cl"]


def _sample(ctx, lights, x, n, seed=3):
    queue = cl.CommandQueue(ctx)
    prg = build_test_program(ctx, KERNEL, DEFINES, FILES)
    rec = light_records(lights)
    lbuf = cl.Buffer(ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=rec)
    y = np.empty((n, 3), np.float32)
    pdf = np.empty(n, np.float32)
    li = np.empty((n, 3), np.float32)
    dropped = np.empty(n, np.int32)
    bufs = [cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, a.nbytes) for a in (y, pdf, li, dropped)]
    x4 = np.array([*x, 0], np.float32).view(cl.cltypes.float3)[0]
    prg.sample(queue, (n,), None, lbuf, x4, np.uint32(seed), *bufs)
    for a, b in zip((y, pdf, li, dropped), bufs):
        cl.enqueue_copy(queue, a, b)
    _sample.dropped = dropped
    return y.astype(np.float64), pdf.astype(np.float64), li.astype(np.float64)


def triangle_solid_angle(x, a, b, c):
    """Van Oosterom & Strackee (1983)."""
    r1, r2, r3 = a - x, b - x, c - x
    l1, l2, l3 = (np.linalg.norm(r) for r in (r1, r2, r3))
    num = abs(np.dot(r1, np.cross(r2, r3)))
    den = l1 * l2 * l3 + np.dot(r1, r2) * l3 + np.dot(r1, r3) * l2 + np.dot(r2, r3) * l1
    return 2.0 * math.atan2(num, den)


def _light(kind, p, e1, e2, emission=(1.0, 2.0, 3.0)):
    return Lights(np.array([kind], np.int32), np.array([p], float), np.array([e1], float),
                  np.array([e2], float), np.array([emission], float))


CASES = {
    "parallelogram": _light(LIGHT_PARALLELOGRAM, (-0.5, 2.0, -0.3), (1.0, 0.0, 0.2), (0.1, 0.0, 0.8)),
    "triangle": _light(LIGHT_TRIANGLE, (0.3, 1.5, 0.0), (0.6, 0.1, 0.0), (-0.2, 0.3, 0.9)),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_area_light_pdf_and_uniformity(ctx_factory, name):
    ctx = ctx_factory()
    lights = CASES[name]
    n_up = lights.normal[0]
    x = np.array([0.1, 0.2, 0.05])
    # Face the light towards x so every sample is usable.
    if np.dot(n_up, lights.p[0] - x) > 0:
        lights = Lights(lights.type, lights.p, lights.e2, lights.e1, lights.emission)
    n = 1 << 16
    y, pdf, li = _sample(ctx, lights, x, n)
    p, e1, e2 = lights.p[0], lights.e1[0], lights.e2[0]
    area = lights.area[0]
    normal = lights.normal[0]

    # The pdf is d^2 / (A cos theta_l), to float32 accuracy.
    v = y - x
    d2 = (v * v).sum(1)
    cos_l = -(v @ normal) / np.sqrt(d2)
    assert np.all(pdf > 0)
    np.testing.assert_allclose(pdf, d2 / (area * cos_l), rtol=2e-4)
    np.testing.assert_allclose(li, np.broadcast_to(lights.emission[0], li.shape), rtol=1e-6)

    # Points lie on the light, uniformly: (a, b) coordinates in 8 x 8 cells (the triangle's
    # lower half of the square, a + b <= 1, mapped by folding).
    ab = np.linalg.lstsq(np.stack([e1, e2], 1), (y - p).T, rcond=None)[0].T
    assert np.all(ab > -1e-4) and np.all(ab < 1 + 1e-4)
    if name == "triangle":
        assert np.all(ab.sum(1) < 1 + 1e-4)
        # Uniform on the triangle <=> (a, b) uniform there; bins of equal area: 36 small
        # triangles/squares are awkward, so test a and b's marginals, which are Beta(1, 2).
        for c in (0, 1):
            edges = np.linspace(0, 1, 17)
            expected = n * np.diff(1 - (1 - edges) ** 2)
            obs = np.histogram(np.clip(ab[:, c], 0, 1), bins=edges)[0]
            assert chi2_test(obs, expected).passed(1e-3)
    else:
        obs = np.histogram2d(np.clip(ab[:, 0], 0, 1), np.clip(ab[:, 1], 0, 1), bins=8,
                             range=((0, 1), (0, 1)))[0]
        assert chi2_test(obs, np.full(64, n / 64)).passed(1e-3)

    # E[1 / pdf] is the solid angle the light subtends (area sampling is unbiased).
    if name == "triangle":
        omega = triangle_solid_angle(x, p, p + e1, p + e2)
    else:
        omega = (triangle_solid_angle(x, p, p + e1, p + e1 + e2)
                 + triangle_solid_angle(x, p, p + e1 + e2, p + e2))
    inv = 1.0 / pdf
    assert abs(inv.mean() - omega) < 4.0 * inv.std() / math.sqrt(n)


def test_area_light_seen_from_behind_gives_no_sample(ctx_factory):
    ctx = ctx_factory()
    lights = CASES["parallelogram"]
    x = lights.p[0] + 0.5 * (lights.e1[0] + lights.e2[0]) - 0.7 * lights.normal[0]
    y, pdf, li = _sample(ctx, lights, x, 256)
    assert np.all(pdf == 0) and np.all(li == 0)


def test_point_light_is_a_delta_with_inverse_square(ctx_factory):
    ctx = ctx_factory()
    lights = _light(LIGHT_POINT, (0.0, 2.0, 0.0), (0, 0, 0), (0, 0, 0), (4.0, 8.0, 12.0))
    x = np.array([0.0, 0.0, 0.0])
    y, pdf, li = _sample(ctx, lights, x, 16)
    np.testing.assert_allclose(y, np.broadcast_to([0, 2, 0], y.shape), atol=1e-6)
    np.testing.assert_allclose(pdf, 1.0)
    np.testing.assert_allclose(li, np.broadcast_to([1.0, 2.0, 3.0], li.shape), rtol=1e-6)


def test_samples_without_a_finite_density_are_dropped_with_a_reason(ctx_factory):
    """A point light at the shading point (distance 0) and a light of area 1e-40 (its
    solid-angle density overflows float32) give pdf 0, no radiance, no NaN, and the reason
    the render counts (DROPPED_ZERO_DISTANCE = 1, DROPPED_INFINITE_PDF = 2)."""
    ctx = ctx_factory()
    point = _light(LIGHT_POINT, (0.5, 0.5, 0.5), (0, 0, 0), (0, 0, 0))
    y, pdf, li = _sample(ctx, point, np.array([0.5, 0.5, 0.5]), 64)
    assert np.all(pdf == 0) and np.all(li == 0) and np.all(_sample.dropped == 1)
    tiny = _light(LIGHT_PARALLELOGRAM, (0.0, 1.0, 0.0), (1e-20, 0.0, 0.0), (0.0, 0.0, 1e-20))
    y, pdf, li = _sample(ctx, tiny, np.array([0.0, 0.0, 0.0]), 64)
    assert np.all(pdf == 0) and np.all(li == 0) and np.all(_sample.dropped == 2)
    assert np.isfinite(y).all()
