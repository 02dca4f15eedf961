/* The one-shadow-ray estimator shared by every light sampler: choose a light with the
 * sampler's pmf, send it the shadow ray, divide by the pmf. The random numbers are drawn
 * before any branch so a sample's later dimensions do not depend on the choice. A sampler
 * that learns from the outcomes (LIGHT_SAMPLER_OUTCOMES) is told each one. */

float nee_light_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    return light_sampler_pmf(s, sp, light);
}

float3 estimate_direct(const Scene *s, const ShadingPoint *sp, Rng *rng, Counters *counters)
{
    float2 u_choice = rng_next2(rng);
    float2 u_light = rng_next2(rng);
#ifdef LIGHT_SAMPLER_OUTCOMES
    float reference_pmf = 0.0f;
    LightChoice c = light_sampler_sample_learning(s, sp, u_choice, &reference_pmf);
#else
    LightChoice c = light_sampler_sample(s, sp, u_choice);
#endif
    if (c.light == NO_LIGHT || !(c.pmf > 0.0f))
        return (float3)(0.0f);
    float3 v = direct_from_light(s, sp, c.light, c.pmf, u_light, counters);
#ifdef LIGHT_SAMPLER_OUTCOMES
    light_sampler_outcome(s, sp, c.light, c.pmf, reference_pmf, v, counters);
#endif
    return v;
}
