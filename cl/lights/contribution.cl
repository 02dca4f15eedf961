/* contribution: pmf proportional to each light's unoccluded contribution at this point
 * (lights/light_weight.cl), chosen in one streaming pass by a weighted reservoir: O(N) time, O(1)
 * memory, no per-point CDF. Light l replaces the current choice with probability
 * w_l / (w_1 + ... + w_l), decided by its own 32-bit coin from Philox keyed by the 48 bits of
 * u. (One uniform remapped after each decision would not do: the decisions' probabilities
 * multiply along the whole history, which soon exhausts any fixed number of bits.) */

LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    LightChoice c;
    c.light = NO_LIGHT;
    c.pmf = 0.0f;
    ulong bits = u48(u);
    philox4x32_key_t key = {{(uint)bits, (uint)(bits >> 32) ^ 0x636f6e74u}};
    philox4x32_ctr_t ctr = {{0u, 0x72657376u, 0u, 0u}};
    philox4x32_ctr_t coins;
    KahanSum total = {0.0f, 0.0f};
    float chosen_w = 0.0f;
    for (int l = 0; l < s->num_lights; ++l) {
        if ((l & 3) == 0) {
            ctr.v[0] = (uint)l >> 2;
            coins = philox4x32(ctr, key);
        }
        float w = light_importance(s, sp, l);
        if (!(w > 0.0f))
            continue;
        kahan_add(&total, w);
        float p = w / total.sum;
        /* coin * 2^-32 keeps its relative precision for small p; p >= 1 always replaces. */
        if (p >= 1.0f || (float)coins.v[l & 3] * 0x1.0p-32f < p) {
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
    return importance_pmf(s, sp, light);
}
