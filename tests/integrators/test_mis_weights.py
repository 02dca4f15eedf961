"""The two sides of multiple importance sampling in cl/integrators/nee.cl weight every
direction so that they sum to 1: the light side's weight (inside direct_from_light, for a
direction found by sampling a point on a light chosen with the estimator's pmf) plus the
BSDF side's (bsdf_hit_weight, which the direct and path integrators give emission found by a
cosine-sampled ray towards the same point). A weight that does not complement the other
biases the image by how far the sum is from 1; the render tests see that only where both
strategies are comparable.

Each weight is read back from the functions the render uses, on the device, for several
lights, shading points and light samples of a small scene without occluders."""

import numpy as np
import pyopencl as cl
import pytest

from manylights.lights import registry as estimators
from manylights.lights.structures import build_structures
from manylights.renderer.layout import scene_initialiser
from manylights.renderer.options import RenderOptions
from manylights.renderer.program import device_options, render_program_spec
from manylights.renderer.records import light_records
from manylights.renderer.scene_params import scene_scalars, scene_view
from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_TRIANGLE, Lights, Scene, Sensor

MIS_ESTIMATORS = sorted(n for n, e in estimators.REGISTRY.items() if e.mis)

KERNEL = """
/* Work-item (k, j, l): shading point k, light sample j (u from us), light l. Writes the
 * light side's weight (per channel, from direct_from_light's value over the unweighted one),
 * the BSDF side's for the same direction, and the light strategy's density. */
kernel void mis_weights(@PARAMS@, global const float *points, global const float *us,
                        int num_u, global float *out)
{
    int k = get_global_id(0), j = get_global_id(1), l = get_global_id(2);
    size_t item = ((size_t)k * num_u + j) * num_lights + l;
    Scene s = @FILL@;
    ShadingPoint sp;
    sp.p = vload3(0, points + 6 * k);
    sp.n = vload3(0, points + 6 * k + 3);
    sp.wo = sp.n;
    sp.albedo = (float3)(0.5f);
    sp.material = 0;
    Counters counters = {0};
    float2 u = vload2(j, us);
    float pmf = nee_light_pmf(&s, &sp, l);
    LightSample ls;
    float3 value = light_sample_value(&s, &sp, l, u, &ls, &counters);
    float3 weighted = pmf > 0.0f ? direct_from_light(&s, &sp, l, pmf, u, &counters) * pmf
                                 : (float3)(0.0f);
    float bsdf_pdf = dot(sp.n, ls.wi) * M_1_PI_F;
    float w_bsdf = bsdf_hit_weight(&s, &sp, l, ls.wi, ls.dist, bsdf_pdf);
    global float *o = out + 6 * item;
    o[0] = value.x > 0.0f ? weighted.x / value.x : -1.0f;   /* -1: no sample to weigh */
    o[1] = value.y > 0.0f ? weighted.y / value.y : -1.0f;
    o[2] = value.z > 0.0f ? weighted.z / value.z : -1.0f;
    o[3] = w_bsdf;
    o[4] = pmf * ls.pdf;
    o[5] = bsdf_pdf;
}
"""


def scene():
    """Lights above and around a floor: large and small, near and far (the last one a
    ceiling low over every point), so the light strategy's density is both far below and far
    above the cosine lobe's."""
    p = np.array([[-0.5, 1.0, -0.5], [0.6, 0.3, 0.2], [-1.5, 2.5, 1.0], [0.0, 0.15, -0.8],
                  [1.2, 0.8, 1.2], [-4.0, 0.4, -4.0]])
    e1 = np.array([[1.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.4], [0.3, 0.0, 0.0],
                   [0.0, 0.5, 0.0], [8.0, 0.0, 0.0]])
    e2 = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.1], [0.4, 0.0, 0.0], [0.0, 0.05, 0.3],
                   [0.0, 0.0, -0.5], [0.0, 0.0, 8.0]])
    kind = np.array([LIGHT_PARALLELOGRAM, LIGHT_PARALLELOGRAM, LIGHT_TRIANGLE,
                     LIGHT_PARALLELOGRAM, LIGHT_TRIANGLE, LIGHT_PARALLELOGRAM], np.int32)
    emission = np.array([[1.0, 2.0, 3.0], [20.0, 20.0, 20.0], [5.0, 3.0, 1.0],
                         [2.0, 2.0, 2.0], [1.0, 1.0, 1.0], [0.1, 0.1, 0.1]])
    lights = Lights(kind, p, e1, e2, emission)
    return Scene(path=None, sensor=Sensor(np.eye(4), 40.0, "x", 4, 4, 1), lights=lights)


def mis_weights(ctx, sc, estimator, points, us):
    queue = cl.CommandQueue(ctx)
    spec = render_program_spec(sc, RenderOptions(estimator=estimator, mis=True))
    assert spec.has("MIS")
    structures = build_structures(sc, spec.structures)
    # The lights and the estimator's structures; no triangles, so nothing occludes (the
    # Scene's other fields are NULL and 0).
    view = scene_view(["lights", "cdf", "num_lights"] + list(structures))
    kernel = KERNEL.replace("@PARAMS@", view.c_params()).replace(
        "@FILL@", scene_initialiser(view.params, "item"))
    prg = cl.Program(ctx, spec.source() + '\n#line 1 "test-kernel"\n' + kernel).build(
        options=spec.options + device_options(ctx))
    mf = cl.mem_flags
    ro = mf.READ_ONLY | mf.COPY_HOST_PTR
    k, j, n = len(points), len(us), len(sc.lights)
    values = {name: cl.Buffer(ctx, ro, hostbuf=np.ascontiguousarray(a))
              for name, a in structures.items()}
    values.update({name: v for name, v in scene_scalars(sc).items() if name in view.names})
    values["lights"] = cl.Buffer(ctx, ro, hostbuf=light_records(sc.lights))
    values["num_lights"] = n
    values["cdf"] = cl.Buffer(ctx, mf.READ_WRITE,
                              4 * (k * j * n * n if spec.has("CDF_SCRATCH") else 1))
    out = np.empty((k, j, n, 6), np.float32)
    bo = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    prg.mis_weights(queue, (k, j, n), None, *view.args(values),
                    cl.Buffer(ctx, ro, hostbuf=np.ascontiguousarray(points, np.float32)),
                    cl.Buffer(ctx, ro, hostbuf=np.ascontiguousarray(us, np.float32)),
                    np.int32(j), bo)
    cl.enqueue_copy(queue, out, bo)
    return out


@pytest.mark.parametrize("estimator", MIS_ESTIMATORS)
def test_light_and_bsdf_weights_sum_to_one(ctx_factory, estimator):
    ctx = ctx_factory()
    rng = np.random.default_rng(5)
    k = 12
    points = np.column_stack([rng.uniform(-1.5, 1.5, k), np.zeros(k), rng.uniform(-1.5, 1.5, k),
                              np.zeros(k), np.ones(k), np.zeros(k)])
    us = rng.random((16, 2))
    out = mis_weights(ctx, scene(), estimator, points, us).reshape(-1, 6)
    has = out[:, 0] >= 0
    assert has.sum() > 0.5 * out.shape[0]     # most (point, light, u) give a sample
    w_light, w_bsdf, p_light, p_bsdf = out[has, :3], out[has, 3], out[has, 4], out[has, 5]
    # The three channels share one weight.
    assert np.allclose(w_light, w_light[:, :1], rtol=1e-5, atol=1e-6)
    total = w_light[:, 0] + w_bsdf
    assert np.allclose(total, 1.0, atol=2e-5), (total.min(), total.max())
    # Each is the power heuristic of the two densities (pbrt-v4, as the file says).
    ratio = (p_bsdf / p_light).astype(np.float64)
    np.testing.assert_allclose(w_light[:, 0], 1.0 / (1.0 + ratio**2), rtol=1e-4, atol=1e-6)
    # Teeth: the densities are comparable for many directions, where a weight of the wrong
    # form (the balance heuristic on one side, say) misses 1 by up to ~0.2.
    mid = (w_bsdf > 0.1) & (w_bsdf < 0.9)
    assert mid.sum() >= 20, mid.sum()
    assert w_bsdf.min() < 0.01 and w_bsdf.max() > 0.99
