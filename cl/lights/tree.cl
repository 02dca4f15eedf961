/* tree: a light sampler that descends the light BVH built on the host (manylights/lights/tree.py;
 * Conty Estevez & Kulla 2018, with pbrt-v4's LightBounds::Importance), by the choices of
 * lights/tree_descent.cl, which explains them. The pmf of a light is the product of the
 * choices' probabilities along its path, which light_sampler_pmf retraces from the light's
 * trail with the same arithmetic, so sample and pmf agree bit for bit. */

LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    LightChoice c;
    c.light = NO_LIGHT;
    c.pmf = 0.0f;
    if (!tree_root_usable(s, sp))
        return c;
    global const LightTreeNode *tree = s->tree;
    FixedUniform f = fixed_uniform(u);
    float pmf = 1.0f;
    int node = tree_descend(tree, sp, 0, 0, TREE_MAX_DEPTH, &f, &pmf, 0, 0);
    if (!tree[node].is_leaf)                  /* cannot happen: the depth is at most 63 */
        return c;
    c.light = tree[node].child;
    c.pmf = pmf;
    return c;
}

float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    if (light < 0 || light >= s->num_lights)
        return 0.0f;
    ulong trail = s->tree_trails[light];
    if (trail >> 63)                          /* not in the tree: zero power */
        return 0.0f;
    if (!tree_root_usable(s, sp))
        return 0.0f;
    float pmf = 1.0f;
    int node = tree_retrace(s->tree, sp, 0, 0, TREE_MAX_DEPTH, trail, &pmf, 0, 0);
    return (s->tree[node].is_leaf && s->tree[node].child == light) ? pmf : 0.0f;
}
