"""The inline replacements of OpenCL builtins (cl/inline_builtins.cl) and the inline sine and
cosine of sample_lambert (cl/integrators/nee.cl) against float64 references, including the special cases
the renderer relies on: fmin/fmax ignore a NaN operand (the slab test's 0 * inf), normalize
survives tiny and huge vectors and keeps the zero vector."""

import numpy as np
import pyopencl as cl

from manylights.renderer.program import COMMON_HEAD

from clprograms import build_test_program

FILES = COMMON_HEAD + ["lights/uniform.cl", "lights/select_one.cl"]

KERNEL = """
kernel void trig(global const float *u, global float *out)
{
    int i = get_global_id(0);
    float2 cs = cos_sin_turns(u[i]);
    out[2 * i] = cs.x;
    out[2 * i + 1] = cs.y;
}

kernel void mulhi(global const ulong *a, global const ulong *b, global ulong *out)
{
    int i = get_global_id(0);
    out[i] = mul_hi(a[i], b[i]);
}

kernel void vec(global const float *a, global const float *b, global float *out)
{
    int i = get_global_id(0);
    float3 x = vload3(i, a), y = vload3(i, b);
    vstore3(normalize(x), 4 * i, out);
    vstore3(fmin(x, y), 4 * i + 1, out);
    vstore3(fmax(x, y), 4 * i + 2, out);
    vstore3(cross(x, y), 4 * i + 3, out);
}
"""


def _run(ctx, name, inputs, out_len):
    queue = cl.CommandQueue(ctx)
    prg = build_test_program(ctx, KERNEL, files=FILES)
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
            for a in inputs]
    out = np.empty(out_len, np.float32)
    ob = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    n = inputs[0].shape[0]
    getattr(prg, name)(queue, (n,), None, *bufs, ob)
    cl.enqueue_copy(queue, out, ob)
    return out


def test_cos_sin_turns_to_float32_accuracy(ctx_factory):
    ctx = ctx_factory()
    rng = np.random.default_rng(5)
    # Every quadrant boundary and its neighbours, a fine grid, and random turns.
    edges = np.array([0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875], np.float32)
    u = np.concatenate([edges, np.nextafter(edges, np.float32(1)), np.nextafter(edges[1:], 0),
                        [np.float32(1) - np.float32(2 ** -24)],
                        np.arange(1 << 16, dtype=np.float32) / (1 << 16),
                        rng.random(1 << 16).astype(np.float32)]).astype(np.float32)
    out = _run(ctx, "trig", [u], 2 * u.size).reshape(-1, 2)
    phi = 2 * np.pi * u.astype(np.float64)
    err = np.abs(out - np.stack([np.cos(phi), np.sin(phi)], axis=1))
    assert err.max() < 2.5 * 2 ** -24, err.max()   # a couple of float32 ulps of 1
    # On the unit circle to float32 rounding, so the direction needs no correction.
    assert np.abs(np.hypot(out[:, 0].astype(np.float64), out[:, 1]) - 1).max() < 4 * 2 ** -24


def test_vector_builtins_and_their_special_cases(ctx_factory):
    ctx = ctx_factory()
    rng = np.random.default_rng(6)
    a = rng.normal(size=(256, 3))
    b = rng.normal(size=(256, 3))
    a[0], a[1], a[2] = [1e-30, -2e-30, 3e-31], [3e30, 1e30, -2e30], [0, 0, 0]
    b[3] = [np.nan, 1.0, np.nan]
    a[4] = [np.nan, np.nan, 2.0]
    a, b = a.astype(np.float32), b.astype(np.float32)
    out = _run(ctx, "vec", [a, b], 256 * 12).reshape(256, 4, 3).astype(np.float64)
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    norm = np.linalg.norm(a64, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = np.where(norm > 0, a64 / norm, 0.0)
    ok = np.isfinite(a64).all(axis=1)
    np.testing.assert_allclose(out[ok, 0], ref[ok], atol=4e-7)
    assert np.array_equal(out[2, 0], [0, 0, 0])
    # fmin / fmax: the other operand where one is NaN, as fmin and fmax are specified.
    np.testing.assert_array_equal(out[:, 1], np.fmin(a64, b64))
    np.testing.assert_array_equal(out[:, 2], np.fmax(a64, b64))
    c = np.cross(a64[5:], b64[5:])
    np.testing.assert_allclose(out[5:, 3], c, rtol=1e-5, atol=1e-5)


def test_mul_hi_64(ctx_factory):
    ctx = ctx_factory()
    queue = cl.CommandQueue(ctx)
    prg = build_test_program(ctx, KERNEL, files=FILES)
    rng = np.random.default_rng(7)
    a = rng.integers(0, 2 ** 64, 4096, dtype=np.uint64, endpoint=False)
    b = rng.integers(0, 2 ** 64, 4096, dtype=np.uint64, endpoint=False)
    a[:4] = [2 ** 64 - 1, 2 ** 64 - 1, 0, 2 ** 63]
    b[:4] = [2 ** 64 - 1, 1, 2 ** 64 - 1, 2]
    mf = cl.mem_flags
    ba, bb = (cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=x) for x in (a, b))
    out = np.empty_like(a)
    bo = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    prg.mulhi(queue, (a.size,), None, ba, bb, bo)
    cl.enqueue_copy(queue, out, bo)
    ref = [(int(x) * int(y)) >> 64 for x, y in zip(a, b)]
    assert [int(v) for v in out] == ref


def test_programs_without_the_inline_builtins_render_the_same_image(monkeypatch):
    """Devices other than PoCL's CPU build with their own builtins (no -DINLINE_BUILTINS):
    that program compiles and renders the same image up to float rounding."""
    from pathlib import Path

    from manylights.renderer import program as kernels
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.passes import Renderer
    from manylights.renderer.loop import render
    from manylights.scene.mitsuba_xml import load_scene
    scene = load_scene(Path(__file__).resolve().parents[2] / "scenes" / "cornell-36.xml")
    scene.sensor.width, scene.sensor.height = 32, 24
    images = []
    for inline in (True, False):
        if not inline:
            monkeypatch.setattr(kernels, "device_options", lambda ctx: [])
        r = Renderer(scene, RenderOptions("tree"))
        images.append(render(scene, spp=4, seed=3, renderer=r).mean)
    a, b = images
    assert abs(a.mean() / b.mean() - 1) < 1e-4
    assert np.mean(np.abs(a - b) <= 1e-3 * np.maximum(np.abs(b), 1e-3)) > 0.99
