"""The Philox-based sampler: uniform in [0, 1), never 1, independent across dimensions and
counters, and a pure function of (seed, pixel, sample, dimension); its blocks are
Philox4x32-10's (Random123's known answers), and rng_init / rng_next hand them out as an
independent numpy Philox says."""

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


# --- known answers: Philox4x32-10 itself, and the numbers rng_init / rng_next make of it ------

# Random123's tests/kat_vectors, the three "philox4x32 10" lines: counter (4 words), key
# (2 words), output (4 words). All zeros, all ones, and hexadecimal digits of pi. A wrong round
# count, multiplier, Weyl constant or key schedule changes every output word.
KAT = [
    ((0x00000000, 0x00000000, 0x00000000, 0x00000000), (0x00000000, 0x00000000),
     (0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8)),
    ((0xffffffff, 0xffffffff, 0xffffffff, 0xffffffff), (0xffffffff, 0xffffffff),
     (0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd)),
    ((0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344), (0xa4093822, 0x299f31d0),
     (0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1)),
]

M0, M1 = 0xD2511F53, 0xCD9E8D57     # Philox4x32 multipliers
W0, W1 = 0x9E3779B9, 0xBB67AE85     # Weyl key increments
MASK = 0xFFFFFFFF


def philox4x32_10(ctr, key):
    """Philox4x32-10 from the published algorithm (Salmon et al. 2011), on numpy uint64 arrays
    of 32-bit words: ctr (..., 4), key (..., 2). Independent of the device's source."""
    c = [np.asarray(ctr, np.uint64)[..., i] for i in range(4)]
    k0, k1 = (np.asarray(key, np.uint64)[..., i] for i in range(2))
    for r in range(10):
        if r:
            k0, k1 = (k0 + np.uint64(W0)) & np.uint64(MASK), (k1 + np.uint64(W1)) & np.uint64(MASK)
        p0, p1 = np.uint64(M0) * c[0], np.uint64(M1) * c[2]
        c = [(p1 >> np.uint64(32)) ^ c[1] ^ k0, p1 & np.uint64(MASK),
             (p0 >> np.uint64(32)) ^ c[3] ^ k1, p0 & np.uint64(MASK)]
    return np.stack(c, axis=-1).astype(np.uint32)


KAT_KERNEL = """
/* One block through rng.cl's own refill, from a counter and key set word by word. */
kernel void philox_block(global const uint *ctr, global const uint *key, global uint *out)
{
    uint i = get_global_id(0);
    Rng r = rng_init(0u, 0u, 0u, 0u);
    for (int w = 0; w < 4; ++w)
        r.ctr.v[w] = ctr[4 * i + w];
    r.key.v[0] = key[2 * i];
    r.key.v[1] = key[2 * i + 1];
    rng_refill(&r);
    for (int w = 0; w < 4; ++w)
        out[4 * i + w] = r.out.v[w];
}

kernel void draw_at(global const uint *args, uint dims, global float *out)
{
    uint i = get_global_id(0);
    Rng r = rng_init(args[4 * i], args[4 * i + 1], args[4 * i + 2], args[4 * i + 3]);
    for (uint d = 0; d < dims; ++d)
        out[i * dims + d] = rng_next(&r);
}
"""


def _kat_program(ctx):
    return build_test_program(ctx, KAT_KERNEL, files=["types.cl", "rng.cl"])


def _device_blocks(ctx, ctr, key):
    queue = cl.CommandQueue(ctx)
    mf = cl.mem_flags
    ctr = np.ascontiguousarray(ctr, np.uint32)
    key = np.ascontiguousarray(key, np.uint32)
    out = np.empty_like(ctr)
    bo = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    _kat_program(ctx).philox_block(queue, (ctr.shape[0],), None,
                                   cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=ctr),
                                   cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=key), bo)
    cl.enqueue_copy(queue, out, bo)
    return out


def test_numpy_philox_reproduces_the_published_vectors():
    """The reference below is right: it gives Random123's known answers."""
    for ctr, key, want in KAT:
        assert philox4x32_10(ctr, key).tolist() == list(want)


def test_device_philox_gives_the_published_vectors(ctx_factory):
    ctx = ctx_factory()
    ctr = np.array([c for c, _, _ in KAT], np.uint32)
    key = np.array([k for _, k, _ in KAT], np.uint32)
    want = np.array([w for _, _, w in KAT], np.uint32)
    got = _device_blocks(ctx, ctr, key)
    assert np.array_equal(got, want), [[f"{x:08x}" for x in row] for row in got]


def test_device_philox_matches_numpy_at_random_counters_and_keys(ctx_factory):
    ctx = ctx_factory()
    rng = np.random.default_rng(123)
    ctr = rng.integers(0, 2**32, (64, 4), dtype=np.uint64).astype(np.uint32)
    key = rng.integers(0, 2**32, (64, 2), dtype=np.uint64).astype(np.uint32)
    assert np.array_equal(_device_blocks(ctx, ctr, key), philox4x32_10(ctr, key))


def test_rng_init_and_next_are_philox_words_in_order(ctx_factory):
    """rng_init(seed, stream, pixel, sample) keys Philox with (seed, stream) at counter
    (pixel, sample, block, 0); rng_next hands out the block's four words in order, each as
    its top 24 bits times 2^-24, then moves to the next block."""
    ctx = ctx_factory()
    args = np.array([[0, 0, 0, 0], [7, 0x6d6c7431, 3, 5], [1, 0x6d6c7431, 65535, 1000],
                     [0xffffffff, 0x6d6c7431, 0xffffffff, 0xffffffff], [0x12345678, 7, 42, 0],
                     [2024, 0xdeadbeef, 1 << 20, 1 << 31]], np.uint32)
    dims = 11                         # three blocks, the last one partly used
    queue = cl.CommandQueue(ctx)
    mf = cl.mem_flags
    out = np.empty((args.shape[0], dims), np.float32)
    bo = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    _kat_program(ctx).draw_at(queue, (args.shape[0],), None,
                              cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=args),
                              np.uint32(dims), bo)
    cl.enqueue_copy(queue, out, bo)
    blocks = np.arange((dims + 3) // 4)
    a = args.astype(np.uint64)
    ctr = np.stack([np.broadcast_to(a[:, None, 2], (len(a), blocks.size)),
                    np.broadcast_to(a[:, None, 3], (len(a), blocks.size)),
                    np.broadcast_to(blocks[None, :], (len(a), blocks.size)),
                    np.zeros((len(a), blocks.size))], axis=-1).astype(np.uint64)
    key = np.broadcast_to(a[:, None, :2], (len(a), blocks.size, 2))
    words = philox4x32_10(ctr, key).reshape(len(a), -1)[:, :dims]
    want = ((words >> 8).astype(np.float64) * 2.0**-24).astype(np.float32)
    assert np.array_equal(out, want)
