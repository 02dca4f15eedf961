/* power: pmf proportional to each light's emitted power, O(1) with a Walker/Vose alias table
 * built in float64 on the host (manylights/lights/alias.py). The keep thresholds are 32-bit and the
 * pmf stored per light is the one the quantised table realises, so sample and pmf agree. */

LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    LightChoice c;
    c.light = NO_LIGHT;
    c.pmf = 0.0f;
    int n = s->num_lights;
    if (n == 0)
        return c;
    float coin;
    uint cell = uniform_index(u, (uint)n, &coin);
    global const AliasEntry *e = &s->alias[cell];
    int l = coin < e->prob ? (int)cell : e->alias;
    if (l == NO_LIGHT)  /* every light has zero power: none can contribute */
        return c;
    c.light = l;
    c.pmf = s->alias[l].pmf;
    return c;
}

float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    return (light >= 0 && light < s->num_lights) ? s->alias[light].pmf : 0.0f;
}
