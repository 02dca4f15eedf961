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

/* 24 random bits scaled by 2^-24: uniform on [0, 1 - 2^-24], so u never reaches 1. */
inline float rng_next(Rng *r)
{
    if (r->used == 4) {
        r->out = philox4x32(r->ctr, r->key);
        r->ctr.v[2] += 1u;
        r->used = 0;
    }
    uint x = r->out.v[r->used++];
    return (float)(x >> 8) * 0x1.0p-24f;
}

inline float2 rng_next2(Rng *r)
{
    float a = rng_next(r);
    float b = rng_next(r);
    return (float2)(a, b);
}
