/* Next-event estimation towards one given light: one sampled point, one shadow ray, and the
 * Lambertian BSDF's side of multiple importance sampling (power heuristic, as pbrt-v4). */

/* Relative ray epsilon: float32 positions carry an error that grows with their magnitude. */
inline float ray_epsilon(float3 p)
{
    float m = fmax(fmax(fabs(p.x), fabs(p.y)), fabs(p.z));
    return 1e-5f * (1.0f + m);
}

/* a^2 / (a^2 + b^2), written as 1 / (1 + (b/a)^2): the squares themselves overflow float32
 * once a density passes ~1.8e19 (a light seen edge-on), and inf / inf is NaN. */
inline float power_heuristic(float a, float b)
{
    if (!(a > 0.0f))
        return 0.0f;
    float r = b / a;
    return 1.0f / (1.0f + r * r);
}

/* Is the segment from the shading point to a point at distance dist along wi free? The ray
 * leaves from the point lifted off its surface and is aimed from there at the light point: a
 * ray lifted but still along wi would run parallel to the segment, meet the light's plane
 * eps / cos(theta_l) before the light point, and, once the light is over 60 degrees off its
 * normal (cos < 1/2), before tmax: the light would shadow itself. */
inline bool visible(const Scene *s, const ShadingPoint *sp, float3 wi, float dist, Counters *counters)
{
    float eps = ray_epsilon(sp->p);
    Ray shadow;
    shadow.o = sp->p + sp->n * eps;
    float3 to = (sp->p + wi * dist) - shadow.o;
    float len = sqrt(dot(to, to));
    if (!(len > 0.0f))
        return false;
    shadow.d = to / len;
    shadow.tmin = 0.0f;
    /* Stop short of the light's surface so the light itself does not occlude. */
    shadow.tmax = len - 2.0f * eps;
    if (!(shadow.tmax > 0.0f))
        return false;
    counters->shadow_rays += 1u;
    bool blocked = occluded(s, shadow);
    counters->shadow_rays_blocked += blocked ? 1u : 0u;
    return !blocked;
}

/* The unoccluded contribution f * Li * cos / pdf of one sample of `light`; sets *ls. */
inline float3 light_sample_value(const Scene *s, const ShadingPoint *sp, int light, float2 u,
                                 LightSample *ls, Counters *counters)
{
    *ls = sample_light(&s->lights[light], sp->p, u);
    if (!(ls->pdf > 0.0f)) {
        counters->dropped_zero_distance += ls->dropped == DROPPED_ZERO_DISTANCE;
        counters->dropped_infinite_pdf += ls->dropped == DROPPED_INFINITE_PDF;
        return (float3)(0.0f);
    }
    float cos_s = dot(sp->n, ls->wi);
    if (!(cos_s > 0.0f))
        return (float3)(0.0f);
    return sp->albedo * (M_1_PI_F * cos_s / ls->pdf) * ls->Li;
}

/* One light sample of `light`, chosen with probability `pmf`, divided by it, with its MIS
 * weight against BSDF sampling when MIS is compiled in. */
float3 direct_from_light(const Scene *s, const ShadingPoint *sp, int light, float pmf, float2 u,
                         Counters *counters)
{
    LightSample ls;
    float3 value = light_sample_value(s, sp, light, u, &ls, counters);
    if (!(value.x > 0.0f || value.y > 0.0f || value.z > 0.0f))
        return (float3)(0.0f);
    if (!visible(s, sp, ls.wi, ls.dist, counters))
        return (float3)(0.0f);
    float w = 1.0f;
#ifdef MIS
    if (!ls.delta)
        w = power_heuristic(pmf * ls.pdf, dot(sp->n, ls.wi) * M_1_PI_F);
#endif
    return value * (w / pmf);
}

/* cos(2 pi u) and sin(2 pi u) for u in [0, 1): reduced exactly to r in [-pi/4, pi/4] about
 * the nearest multiple of pi/2, then Taylor series to degree 10 and 9 (truncation below 2e-9),
 * about as accurate as float32 allows. The builtins sin and cos are library calls on PoCL
 * (with a general argument reduction), and were a fifth of a direct sample's time. */
ALWAYS_INLINE float2 cos_sin_turns(float u)
{
    float x = 4.0f * u;                  /* exact */
    float k = (float)(int)(x + 0.5f);    /* nearest integer (x >= 0; rint is a call) */
    float r = (x - k) * M_PI_2_F;        /* x - k is exact: |x - k| <= 1/2 (+ 1 ulp) */
    float r2 = r * r;
    float c = 1.0f + r2 * (-1.0f / 2 + r2 * (1.0f / 24 + r2 * (-1.0f / 720 + r2 * (1.0f / 40320
              + r2 * (-1.0f / 3628800)))));
    float s = r * (1.0f + r2 * (-1.0f / 6 + r2 * (1.0f / 120 + r2 * (-1.0f / 5040
              + r2 * (1.0f / 362880)))));
    int q = (int)k & 3;
    return q == 0 ? (float2)(c, s) : (q == 1 ? (float2)(-s, c) : (q == 2 ? (float2)(-c, -s)
                                                                         : (float2)(s, -c)));
}

/* Cosine-weighted direction about sp->n; pdf = cos / pi. */
inline float3 sample_lambert(const ShadingPoint *sp, float2 u, float *pdf)
{
    float r = sqrt(u.x);
    float2 cs = cos_sin_turns(u.y);
    float3 n = sp->n;
    /* Duff et al. 2017: an orthonormal basis without a branch on the normal's direction. */
    float sign = copysign(1.0f, n.z);
    float a = -1.0f / (sign + n.z);
    float b = n.x * n.y * a;
    float3 t = (float3)(1.0f + sign * n.x * n.x * a, sign * b, -sign * n.x);
    float3 bt = (float3)(b, sign + n.y * n.y * a, -n.y);
    float z = sqrt(fmax(0.0f, 1.0f - u.x));
    float3 wi = normalize(r * cs.x * t + r * cs.y * bt + z * n);
    *pdf = fmax(dot(wi, n), 0.0f) * M_1_PI_F;
    return wi;
}

/* MIS weight of emission found by a BSDF-sampled ray from `from` that hit `light` at
 * distance dist: the light strategy would have produced it with pmf(light) * pdf. */
inline float bsdf_hit_weight(const Scene *s, const ShadingPoint *from, int light, float3 wi,
                             float dist, float bsdf_pdf)
{
    float p_light = nee_light_pmf(s, from, light) * area_light_pdf(&s->lights[light], wi, dist);
    return power_heuristic(bsdf_pdf, p_light);
}

/* Next-event estimation at a vertex: SHADOW_RAYS estimates of the chosen estimator, averaged. */
inline float3 next_event(const Scene *s, const ShadingPoint *sp, Rng *rng, Counters *counters)
{
    float3 sum = (float3)(0.0f);
    for (int k = 0; k < SHADOW_RAYS; ++k)
        sum += estimate_direct(s, sp, rng, counters);
    return sum * (1.0f / (float)SHADOW_RAYS);
}

/* The shading point at a hit; false where the one-sided material faces away from wo. */
inline bool shading_point(const Scene *s, Ray ray, Hit h, ShadingPoint *sp)
{
    float3 v0 = tri_vertex(s->tri_packets, h.tri, 0);
    float3 v1 = tri_vertex(s->tri_packets, h.tri, 1);
    float3 v2 = tri_vertex(s->tri_packets, h.tri, 2);
    /* From the barycentrics rather than o + t d: closer to the surface in float32. */
    sp->p = v0 + h.b1 * (v1 - v0) + h.b2 * (v2 - v0);
    sp->n = triangle_normal(v0, v1, v2);
    sp->wo = -ray.d;
    sp->material = s->tri_material[h.tri];
    global const Material *m = &s->materials[sp->material];
    if (m->twosided && dot(sp->n, sp->wo) < 0.0f)
        sp->n = -sp->n;
    sp->albedo = vload3(0, m->reflectance);
    /* One-sided Lambertian: nothing is reflected towards the back side. */
    return dot(sp->n, sp->wo) > 0.0f;
}

/* Emitted radiance towards -ray.d if the hit triangle is the front of an area light. */
inline float3 hit_emission(const Scene *s, Hit h, float3 wo, int *light)
{
    *light = s->tri_light[h.tri];
    if (*light != NO_LIGHT && dot(vload3(0, s->lights[*light].n), wo) > 0.0f)
        return vload3(0, s->lights[*light].emission);
    *light = NO_LIGHT;
    return (float3)(0.0f);
}
