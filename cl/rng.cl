/* Counter-based random numbers (Philox4x32-10, Random123 as shipped with pyopencl).
 * key = (seed, stream), counter = (pixel, sample index, dimension block, 0): a sample's numbers
 * depend only on these, never on pass size, launch order or device, which is what makes renders
 * reproducible bit for bit and lets any process render any pass. */
#include <pyopencl-random123/philox.cl>

typedef struct {
    philox4x32_key_t key;
    philox4x32_ctr_t ctr;
    philox4x32_ctr_t out;
    int used;   /* how many of out's four words have been handed out */
} Rng;

#define RNG_STREAM_RENDER 0x6d6c7431u

inline Rng rng_init(uint seed, uint stream, uint pixel, uint sample)
{
    Rng r;
    r.key.v[0] = seed;
    r.key.v[1] = stream;
    r.ctr.v[0] = pixel;
    r.ctr.v[1] = sample;
    r.ctr.v[2] = 0u;
    r.ctr.v[3] = 0u;
    r.used = 4;
    return r;
}

/* The next block of four words: once every four numbers, so left a call. */
__attribute__((noinline)) void rng_refill(Rng *r)
{
    r->out = philox4x32(r->ctr, r->key);
    r->ctr.v[2] += 1u;
    r->used = 0;
}

/* 24 random bits scaled by 2^-24: uniform on [0, 1 - 2^-24], so u never reaches 1. */
ALWAYS_INLINE float rng_next(Rng *r)
{
    if (r->used == 4)
        rng_refill(r);
    uint x = r->out.v[r->used++];
    return (float)(x >> 8) * 0x1.0p-24f;
}

ALWAYS_INLINE float2 rng_next2(Rng *r)
{
    float a = rng_next(r);
    float b = rng_next(r);
    return (float2)(a, b);
}

/* Two 24-bit uniforms as one 48-bit integer, for choices that need more than a float's
 * precision: with 10^6 lights, floor(u * N) from 24 bits would give some lights 16 chances in
 * 2^24 and others 17 (a 6 % bias). */
ALWAYS_INLINE ulong u48(float2 u)
{
    return ((ulong)(u.x * 0x1.0p24f) << 24) | (ulong)(u.y * 0x1.0p24f);
}

/* An index uniform in [0, n) and, in *rest, a fresh uniform in [0, 1) from the bits the
 * index did not use (at least 24 for n <= 2^24). */
inline uint uniform_index(float2 u, uint n, float *rest)
{
    ulong frac = u48(u) << 16;          /* a 64-bit fixed-point fraction */
    uint i = (uint)mul_hi(frac, (ulong)n);
    ulong low = frac * (ulong)n;        /* the fraction left over inside cell i */
    *rest = (float)(low >> 40) * 0x1.0p-24f;
    return i;
}

/* A 48-bit uniform spent on a sequence of weighted binary choices in fixed point: a descent
 * whose choices' probabilities multiply to the pmf of what it returns (a tree), so it spends
 * log2(1 / pmf) bits. (Not for a reservoir: there the probabilities of every decision along
 * the history multiply, and the bits run out.) Remapping a float u after each choice would leave few
 * bits for the last choices (a float has 24): a 17-level tree would decide its last levels
 * with ~7 bits, off by ~1 % from the pmf it reports. Here each choice is exact to 2^-31 and
 * 1/r, with r the bits' range left (2^48 at the start). */
typedef struct {
    ulong x;   /* uniform in [0, r) */
    ulong r;
} FixedUniform;

inline FixedUniform fixed_uniform(float2 u)
{
    FixedUniform f;
    f.x = u48(u);
    f.r = (ulong)1 << 48;
    return f;
}

/* True with probability p; afterwards x is uniform over the part chosen. A choice with p > 0
 * keeps at least one value while any are left, so it is never made impossible. */
inline bool fixed_choose(FixedUniform *f, float p)
{
    if (!(p > 0.0f))
        return false;
    uint pq = (uint)(fmin(p, 1.0f) * 0x1.0p31f);
    ulong t = f->r < ((ulong)1 << 32) ? (f->r * pq) >> 31 : ((f->r >> 16) * pq) >> 15;
    if (t == 0 && f->r > 1)
        t = 1;
    if (f->x < t) {
        f->r = t;
        return true;
    }
    f->x -= t;
    f->r -= t;
    return false;
}
