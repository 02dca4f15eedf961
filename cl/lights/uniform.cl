/* uniform: every light with pmf 1/N (one light chosen at random). */

LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    LightChoice c;
    int n = s->num_lights;
    if (n == 0) {
        c.light = NO_LIGHT;
        c.pmf = 0.0f;
        return c;
    }
    float unused;
    c.light = (int)uniform_index(u, (uint)n, &unused);
    c.pmf = 1.0f / (float)n;
    return c;
}

float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    return (light >= 0 && light < s->num_lights) ? 1.0f / (float)s->num_lights : 0.0f;
}
