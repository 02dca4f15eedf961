/* tree: a light sampler that descends the light BVH built on the host (manylights/lights/tree.py;
 * Conty Estevez & Kulla 2018, with pbrt-v4's LightBounds::Importance), by the choices of
 * lights/tree_descent.cl, which explains them. The pmf of a light is the product of the
 * choices' probabilities along its path, which light_sampler_pmf retraces from the light's
 * trail with the same arithmetic, so sample and pmf agree bit for bit. */

LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    return tree_sampler_sample(s, sp, u, 0, 0, 0);
}

float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    return tree_sampler_pmf(s, sp, light, 0, 0);
}
