/* Next-event estimation towards one given light: one sampled point, one shadow ray.
 * Returns f * Li * cos / pdf (the selection pmf is the caller's to divide by). */

inline float3 spawn_offset(const ShadingPoint *sp, float eps)
{
    return sp->p + sp->n * eps;
}

/* Relative ray epsilon: float32 positions carry an error that grows with their magnitude. */
inline float ray_epsilon(float3 p)
{
    float m = fmax(fmax(fabs(p.x), fabs(p.y)), fabs(p.z));
    return 1e-5f * (1.0f + m);
}

float3 direct_from_light(const Scene *s, const ShadingPoint *sp, int light, float2 u, uint *shadow_rays)
{
    LightSample ls = sample_light(&s->lights[light], sp->p, u);
    if (!(ls.pdf > 0.0f))
        return (float3)(0.0f);
    float cos_s = dot(sp->n, ls.wi);
    if (!(cos_s > 0.0f))
        return (float3)(0.0f);
    float eps = ray_epsilon(sp->p);
    Ray shadow;
    shadow.o = spawn_offset(sp, eps);
    shadow.d = ls.wi;
    shadow.tmin = 0.0f;
    /* Stop short of the light's surface so the light itself does not occlude. */
    shadow.tmax = ls.dist - 2.0f * eps;
    if (!(shadow.tmax > 0.0f))
        return (float3)(0.0f);
    *shadow_rays += 1u;
    if (occluded(s, shadow))
        return (float3)(0.0f);
    return sp->albedo * (M_1_PI_F * cos_s / ls.pdf) * ls.Li;
}
