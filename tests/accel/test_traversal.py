"""Ray-triangle intersection and BVH traversal on the device, against numpy brute force."""

import numpy as np
import pyopencl as cl
import pytest

from manylights.accel.bvh import build_bvh, intersect_brute
from manylights.accel.wide_bvh import build_wide_bvh, prune_bvh

from clprograms import build_test_program

KERNEL = """
kernel void trace(global const TrianglePacket *tri_packets, global const WideBVHNode *nodes,
                  int num_triangles,
                  global const float *rays, global float *t_out, global int *tri_out,
                  global int *occluded_out)
{
    uint i = get_global_id(0);
    Scene s;
    s.tri_packets = tri_packets;
    s.nodes = nodes;
    s.num_triangles = num_triangles;
    s.num_lights = 0;
    Ray r;
    r.o = vload3(0, rays + 8 * i);
    r.d = vload3(0, rays + 8 * i + 3);
    r.tmin = rays[8 * i + 6];
    r.tmax = rays[8 * i + 7];
    Hit h = intersect_closest(&s, r);
    t_out[i] = h.tri == NO_HIT ? INFINITY : h.t;
    tri_out[i] = h.tri;
    occluded_out[i] = occluded(&s, r) ? 1 : 0;
}
"""


def triangle_soup(rng, n, kind):
    if kind == "uniform":
        centres = rng.uniform(-1, 1, (n, 1, 3))
    else:  # clustered: a few dense blobs and long thin triangles
        blobs = rng.uniform(-1, 1, (5, 3))
        centres = blobs[rng.integers(0, 5, n)][:, None] + rng.normal(0, 0.05, (n, 1, 3))
    size = 0.08 if kind == "uniform" else rng.choice([0.01, 0.5], (n, 1, 1))
    return (centres + rng.normal(0, 1, (n, 3, 3)) * size).astype(np.float32)


def trace(ctx, tris, o, d, tmin, tmax, bvh=None):
    queue = cl.CommandQueue(ctx)
    bvh = build_bvh(tris) if bvh is None else bvh
    wide = build_wide_bvh(bvh, tris)
    prg = build_test_program(ctx, KERNEL, files=["types.cl", "accel/geometry.cl", "accel/bvh.cl"])
    mf = cl.mem_flags
    rays = np.zeros((len(o), 8), np.float32)
    rays[:, :3], rays[:, 3:6], rays[:, 6], rays[:, 7] = o, d, tmin, tmax
    ins = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)
           for a in (wide.packets, wide.nodes, rays)]
    t = np.empty(len(o), np.float32)
    tri = np.empty(len(o), np.int32)
    occ = np.empty(len(o), np.int32)
    outs = [cl.Buffer(ctx, mf.WRITE_ONLY, a.nbytes) for a in (t, tri, occ)]
    prg.trace(queue, (len(o),), None, ins[0], ins[1], np.int32(len(tris)), ins[2], *outs)
    for a, b in zip((t, tri, occ), outs):
        cl.enqueue_copy(queue, a, b)
    # Map packet slots back to the input's triangles.
    order = np.append(wide.slot_triangle, -1)  # index -1 (no hit) maps to -1
    orig = order[tri]
    return t.astype(np.float64), orig, occ.astype(bool)


@pytest.mark.parametrize("kind", ["uniform", "clustered"])
def test_closest_and_any_hit_match_brute_force(ctx_factory, kind):
    ctx = ctx_factory()
    rng = np.random.default_rng(11 if kind == "uniform" else 12)
    tris = triangle_soup(rng, 3000, kind)
    n = 4000
    o = rng.uniform(-1.5, 1.5, (n, 3))
    target = rng.uniform(-1, 1, (n, 3))
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tmax = np.where(rng.random(n) < 0.5, np.inf, rng.uniform(0.1, 2.0, n))
    t, tri, occ = trace(ctx, tris, o, d, 0.0, tmax)
    t_ref, tri_ref, = intersect_brute(tris, o.astype(np.float32), d.astype(np.float32), 0.0, tmax)
    hit_ref = np.isfinite(t_ref)
    # Rays that graze an edge or tie two triangles may differ in float32; they are rare.
    agree = (np.isfinite(t) == hit_ref)
    assert agree.mean() > 0.998, agree.mean()
    both = agree & hit_ref
    np.testing.assert_allclose(t[both], t_ref[both], rtol=1e-4, atol=1e-5)
    same_tri = tri[both] == tri_ref[both]
    # A different triangle is only acceptable at (nearly) the same distance.
    assert np.allclose(t[both][~same_tri], t_ref[both][~same_tri], rtol=1e-4)
    assert hit_ref.sum() > n // 4  # the test exercises hits, not just misses
    # Any-hit agrees with "the closest hit exists".
    assert (occ == np.isfinite(t)).mean() > 0.998


def test_axis_parallel_rays_and_empty_scene(ctx_factory):
    ctx = ctx_factory()
    tris = np.array([[[-1, -1, 0], [1, -1, 0], [0, 1, 0]]], np.float32)
    o = np.array([[0, 0, 1], [0, 0, -1], [5, 0, 1], [0, -0.5, 2]], float)
    d = np.array([[0, 0, -1], [0, 0, 1], [0, 0, -1], [0, 0, -1]], float)
    t, tri, occ = trace(ctx, tris, o, d, 0.0, np.inf)
    np.testing.assert_allclose(t, [1, 1, np.inf, 2])
    assert list(tri) == [0, 0, -1, 0] and list(occ) == [True, True, False, True]
    # tmax before the triangle: no hit, not occluded.
    t, tri, occ = trace(ctx, tris, o[:1], d[:1], 0.0, 0.5)
    assert tri[0] == -1 and not occ[0]
    t, tri, occ = trace(ctx, np.zeros((0, 3, 3), np.float32), o, d, 0.0, np.inf)
    assert np.all(tri == -1) and not occ.any()


def test_pruned_bvh_traces_as_its_triangles_alone(ctx_factory):
    """prune_bvh (the emitter BVH cut out of the scene's): closest and any hit over the kept
    triangles, against brute force over them alone; boxes nest and hold their triangles."""
    ctx = ctx_factory()
    rng = np.random.default_rng(13)
    tris = triangle_soup(rng, 4000, "clustered")
    keep = rng.random(len(tris)) < 0.25
    keep[:3] = True
    pruned, kept = prune_bvh(build_bvh(tris), tris, keep)
    sub = tris[kept]
    assert np.array_equal(kept, np.nonzero(keep)[0])
    assert np.array_equal(np.sort(pruned.order), np.arange(len(sub)))
    nodes = pruned.nodes
    inner = np.nonzero(nodes["count"] == 0)[0]
    for c in (nodes["first"][inner], nodes["first"][inner] + 1):
        assert np.all(nodes["bmin"][c] >= nodes["bmin"][inner])
        assert np.all(nodes["bmax"][c] <= nodes["bmax"][inner])
    leaf = np.nonzero(nodes["count"] > 0)[0]
    for i in leaf[:200]:
        t = sub[pruned.order[nodes["first"][i]:nodes["first"][i] + nodes["count"][i]]]
        assert np.all(t.min(axis=(0, 1)) >= nodes["bmin"][i])
        assert np.all(t.max(axis=(0, 1)) <= nodes["bmax"][i])
    n = 3000
    o = rng.uniform(-1.5, 1.5, (n, 3))
    d = sub[rng.integers(0, len(sub), n)].mean(axis=1) - o   # aimed at kept triangles
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, tri, occ = trace(ctx, sub, o, d, 0.0, np.inf, bvh=pruned)
    t_ref, _ = intersect_brute(sub, o.astype(np.float32), d.astype(np.float32), 0.0, np.inf)
    agree = np.isfinite(t) == np.isfinite(t_ref)
    assert agree.mean() > 0.998 and np.isfinite(t_ref).mean() > 0.5
    both = agree & np.isfinite(t_ref)
    np.testing.assert_allclose(t[both], t_ref[both], rtol=1e-4, atol=1e-5)
    assert (occ == np.isfinite(t)).mean() > 0.998
    # Nothing kept: an empty tree.
    assert prune_bvh(build_bvh(tris), tris, np.zeros(len(tris), bool))[0].empty
