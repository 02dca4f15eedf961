/* all: one shadow ray to every light, no choice (the seed's direct_illumination). */

float3 estimate_direct(const Scene *s, const ShadingPoint *sp, Rng *rng, uint *shadow_rays)
{
    float3 sum = (float3)(0.0f);
    for (int l = 0; l < s->num_lights; ++l)
        sum += direct_from_light(s, sp, l, rng_next2(rng), shadow_rays);
    return sum;
}
