"""Next-event estimation against the exact irradiance of a small light seen at grazing
angles, with the light's own triangles in the BVH: a shadow ray must stop short of the light
whatever the angle (a ray offset along the surface normal but aimed from the unoffset point
met the light's plane before its tmax once the light was more than 60 degrees off its
normal, and the light shadowed itself)."""

import numpy as np
import pyopencl as cl

from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import Renderer
from manylights.scene.mitsuba_xml import parse_scene_string

from clprograms import build_test_program

# A 10 x 10 floor facing up at y = 0; a 0.05 x 0.05 light facing down at y = 1, radiance 1.
SCENE = """<scene version="3.0.0">
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0 3 3" target="0 0 0" up="0 1 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
  </sensor>
  <bsdf type="diffuse" id="white"><rgb name="reflectance" value="1 1 1"/></bsdf>
  <shape type="rectangle"><transform name="to_world"><matrix value="5 0 0 0 0 0 5 0 0 -5 0 0 0 0 0 1"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><matrix value="0.025 0 0 0 0 0 -0.025 1 0 0.025 0 0 0 0 0 1"/></transform><ref id="white"/><emitter type="area"><rgb name="radiance" value="1 1 1"/></emitter></shape>
</scene>
"""

KERNEL = """
kernel void nee_at(global const TrianglePacket *tri_packets, global const int *tri_material,
                   global const int *tri_light, global const WideBVHNode *nodes,
                   global const Material *materials, global const Light *lights,
                   int num_triangles, int num_lights, global const float *points,
                   uint items_per_point, uint per_item, global float *out)
{
    uint g = get_global_id(0);
    uint k = g / items_per_point;
    Scene s;
    s.tri_packets = tri_packets;
    s.tri_material = tri_material;
    s.tri_light = tri_light;
    s.nodes = nodes;
    s.materials = materials;
    s.lights = lights;
    s.num_triangles = num_triangles;
    s.num_lights = num_lights;
    ShadingPoint sp;
    sp.p = vload3(k, points);
    sp.n = (float3)(0.0f, 1.0f, 0.0f);
    sp.wo = sp.n;
    sp.albedo = (float3)(1.0f);
    sp.material = 0;
    Counters c = {0u, 0u, 0u};
    float sum = 0.0f;
    for (uint i = 0; i < per_item; ++i) {
        Rng r = rng_init(5u, 9u, k, g * per_item + i);
        sum += next_event(&s, &sp, &r, &c).x;
    }
    out[g] = sum / (float)per_item;
}
"""


def lambert_irradiance(p, n, corners):
    """Exact irradiance at p (normal n) from a uniform polygon of radiance 1 (float64)."""
    a = corners - p
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    total = 0.0
    for i in range(len(a)):
        u, v = a[i], a[(i + 1) % len(a)]
        c = np.cross(u, v)
        total += np.arccos(np.clip(u @ v, -1, 1)) * (n @ c) / np.linalg.norm(c)
    return abs(total) / 2


def test_shadow_rays_reach_a_light_seen_at_grazing_angles():
    scene = parse_scene_string(SCENE)
    r = Renderer(scene, RenderOptions("uniform", mis=False))
    ctx, queue = r.ctx, r.queue   # the scene's buffers live in the renderer's context
    prg = build_test_program(ctx, KERNEL, defines=r.spec.defines, files=list(r.spec.files[:-1]))
    # Light 0 to 78 degrees off its normal (cos 1 to 0.2), on the floor below and beside it.
    xs = np.array([0.0, 0.7, 1.5, 2.2, 3.0, 5.0 * 0.98])
    points = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], axis=1).astype(np.float32)
    items, per_item = 64, 1024
    mf = cl.mem_flags
    b = r.buffers
    pts = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=points)
    out = np.empty(len(xs) * items, np.float32)
    ob = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    prg.nee_at(queue, (out.size,), None, b["tri_packets"], b["tri_material"], b["tri_light"],
               b["nodes"], b["materials"], b["lights"], np.int32(scene.num_triangles),
               np.int32(len(scene.lights)), pts, np.uint32(items), np.uint32(per_item), ob)
    cl.enqueue_copy(queue, out, ob)
    est = out.reshape(len(xs), items).astype(np.float64)
    mean = est.mean(axis=1)
    se = est.std(axis=1, ddof=1) / np.sqrt(items)
    h = 0.025
    corners = np.array([[-h, 1, -h], [h, 1, -h], [h, 1, h], [-h, 1, h]])
    exact = np.array([lambert_irradiance(p, np.array([0.0, 1, 0]), corners) / np.pi
                      for p in points.astype(np.float64)])
    z = (mean - exact) / np.maximum(se, 1e-12 * exact)
    assert np.all(np.abs(z) < 4.0), (mean / exact, z)
    assert np.all(np.abs(mean / exact - 1) < 0.02), mean / exact
