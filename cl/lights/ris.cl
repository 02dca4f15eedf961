/* ris: resampled importance sampling (Talbot et al. 2005). RIS_CANDIDATES light samples are
 * drawn from a cheap source (power or tree, light_sampler_sample of that file), each weighted
 * by w = p_hat / p with the target p_hat = luminance of its unoccluded contribution; one is
 * kept with probability w / sum(w) and gets the one shadow ray:
 *     estimate = value(y) / p_hat(y) * sum(w) / M.
 * For a light sample, value = f Li cos / pdf and p = pmf * pdf, so w = luminance(value) / pmf
 * (point lights alike, their pdf being 1 in the same discrete measure). The density of the
 * kept sample is not tractable, so RIS is not combined with BSDF sampling by MIS. */

float nee_light_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    return 0.0f;  /* unused: the host compiles RIS without MIS */
}

float3 estimate_direct(const Scene *s, const ShadingPoint *sp, Rng *rng, Counters *counters)
{
    float wsum = 0.0f;
    float3 kept_value = (float3)(0.0f);
    float3 kept_wi = (float3)(0.0f);
    float kept_dist = 0.0f;
    for (int k = 0; k < RIS_CANDIDATES; ++k) {
        float2 u_choice = rng_next2(rng);
        float2 u_point = rng_next2(rng);
        float u_keep = rng_next(rng);
        LightChoice c = light_sampler_sample(s, sp, u_choice);
        if (c.light == NO_LIGHT || !(c.pmf > 0.0f))
            continue;
        LightSample ls;
        float3 value = light_sample_value(s, sp, c.light, u_point, &ls, counters);
        float w = luminance(value) / c.pmf;
        if (!(w > 0.0f))
            continue;
        wsum += w;
        if (u_keep * wsum < w) {
            kept_value = value;
            kept_wi = ls.wi;
            kept_dist = ls.dist;
        }
    }
    if (!(wsum > 0.0f))
        return (float3)(0.0f);
    if (!visible(s, sp, kept_wi, kept_dist, counters))
        return (float3)(0.0f);
    /* g / p_hat = g / lum(g) = value / lum(value): the pdf cancels. */
    return kept_value * (wsum / ((float)RIS_CANDIDATES * luminance(kept_value)));
}
