"""The Philox-based sampler: uniform in [0, 1), never 1, independent across dimensions and
counters, and a pure function of (seed, pixel, sample, dimension)."""

import numpy as np
import pyopencl as cl

from manylights.analysis.stats import chi2_test, sidak_alpha

from clprograms import build_test_program

KERNEL = """
kernel void draw(uint seed, uint sample, uint dims, global float *out)
{
    uint pixel = get_global_id(0);
    Rng r = rng_init(seed, RNG_STREAM_RENDER, pixel, sample);
    for (uint d = 0; d < dims; ++d)
        out[pixel * dims + d] = rng_next(&r);
}
"""


def _draw(ctx, seed, sample, pixels, dims):
    queue = cl.CommandQueue(ctx)
    prg = build_test_program(ctx, KERNEL, files=["types.cl", "rng.cl"])
    out = np.empty((pixels, dims), np.float32)
    buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
    prg.draw(queue, (pixels,), None, np.uint32(seed), np.uint32(sample), np.uint32(dims), buf)
    cl.enqueue_copy(queue, out, buf)
    return out


def test_uniform_and_independent(ctx_factory):
    ctx = ctx_factory()
    u = _draw(ctx, seed=7, sample=3, pixels=1 << 16, dims=8).astype(np.float64)
    assert u.min() >= 0.0 and u.max() < 1.0
    tests = []
    # Each dimension alone: 64 equal bins.
    for d in range(u.shape[1]):
        obs = np.histogram(u[:, d], bins=64, range=(0, 1))[0]
        tests.append(chi2_test(obs, np.full(64, u.shape[0] / 64)))
    # Neighbouring dimensions jointly (within and across Philox blocks): 16 x 16 bins.
    for d in (0, 2, 3, 6):
        obs = np.histogram2d(u[:, d], u[:, d + 1], bins=16, range=((0, 1), (0, 1)))[0]
        tests.append(chi2_test(obs, np.full(256, u.shape[0] / 256)))
    alpha = sidak_alpha(0.01, len(tests))
    for t in tests:
        assert t.passed(alpha), t


def test_deterministic_and_keyed(ctx_factory):
    ctx = ctx_factory()
    a = _draw(ctx, 1, 0, 1024, 6)
    assert np.array_equal(a, _draw(ctx, 1, 0, 1024, 6))
    # Another seed or sample index gives other numbers, uncorrelated with these.
    for b in (_draw(ctx, 2, 0, 1024, 6), _draw(ctx, 1, 1, 1024, 6)):
        assert not np.array_equal(a, b)
        r = np.corrcoef(a.ravel(), b.ravel())[0, 1]
        assert abs(r) < 4.0 / np.sqrt(a.size)
    # The first dimensions do not depend on how many are drawn after them.
    assert np.array_equal(a[:, :4], _draw(ctx, 1, 0, 1024, 4))


def test_chi2_rejects_a_biased_generator():
    """The test above can fail: a slightly non-uniform histogram is rejected."""
    rng = np.random.default_rng(0)
    u = rng.random(1 << 16) ** 1.05
    obs = np.histogram(u, bins=64, range=(0, 1))[0]
    assert not chi2_test(obs, np.full(64, u.size / 64)).passed(0.01)
