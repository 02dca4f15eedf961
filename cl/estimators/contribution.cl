/* contribution: pmf proportional to each light's unoccluded contribution at this point
 * (light_weight.cl), chosen in one streaming pass by a weighted reservoir: O(N) time, O(1)
 * memory, no per-point CDF. The reservoir spends one 48-bit uniform (fixed_choose): light l
 * replaces the current choice with probability w_l / (w_1 + ... + w_l). */

LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    LightChoice c;
    c.light = NO_LIGHT;
    c.pmf = 0.0f;
    FixedUniform f = fixed_uniform(u);
    KahanSum total = {0.0f, 0.0f};
    float chosen_w = 0.0f;
    for (int l = 0; l < s->num_lights; ++l) {
        float w = light_importance(s, sp, l);
        if (!(w > 0.0f))
            continue;
        kahan_add(&total, w);
        if (fixed_choose(&f, w / total.sum)) {
            c.light = l;
            chosen_w = w;
        }
    }
    if (c.light != NO_LIGHT)
        c.pmf = chosen_w / total.sum;
    return c;
}

float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    if (light < 0 || light >= s->num_lights)
        return 0.0f;
    float w = light_importance(s, sp, light);
    return w > 0.0f ? w / total_importance(s, sp) : 0.0f;
}
