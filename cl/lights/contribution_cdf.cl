/* contribution-cdf: the literal variant of `contribution` (a CDF per point, as the original assignment described it): the same per-light weights,
 * normalised into an explicit per-point CDF (a scratch array of N floats per work-item), and
 * the first entry >= u found by binary search. Kept to measure against the streaming
 * reservoir. Its CDF is float32 (compensated running sum) and u has 24 bits, so lights
 * whose share is below ~2^-24 are chosen with the resolution of u, not their pmf: the
 * reservoir of `contribution` has no such limit. */

LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    LightChoice c;
    c.light = NO_LIGHT;
    c.pmf = 0.0f;
    int n = s->num_lights;
    KahanSum total = {0.0f, 0.0f};
    for (int l = 0; l < n; ++l) {
        float w = light_importance(s, sp, l);
        if (w > 0.0f)
            kahan_add(&total, w);
        s->cdf[l] = total.sum;
    }
    if (!(total.sum > 0.0f))
        return c;
    float target = u.x * total.sum;
    /* First l with cdf[l] > target: lights of weight 0 have cdf[l] == cdf[l-1], never chosen. */
    int lo = 0, hi = n - 1;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (s->cdf[mid] > target)
            hi = mid;
        else
            lo = mid + 1;
    }
    float w = lo == 0 ? s->cdf[0] : s->cdf[lo] - s->cdf[lo - 1];
    if (!(w > 0.0f))
        return c;
    c.light = lo;
    /* The pmf of the light's weight, not of the CDF step, so it equals light_sampler_pmf. */
    c.pmf = light_importance(s, sp, lo) / total.sum;
    return c;
}

float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    return importance_pmf(s, sp, light);
}
