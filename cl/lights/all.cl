/* all: one shadow ray to every light, no choice (the exhaustive estimator). For MIS
 * every light is "chosen" with probability 1. */

float nee_light_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    return 1.0f;
}

float3 estimate_direct(const Scene *s, const ShadingPoint *sp, Rng *rng, Counters *counters)
{
    float3 sum = (float3)(0.0f);
    for (int l = 0; l < s->num_lights; ++l)
        sum += direct_from_light(s, sp, l, 1.0f, rng_next2(rng), counters);
    return sum;
}
