/* The unoccluded contribution of a whole light to a Lambertian shading point, as one number:
 * the importance `contribution` and `contribution-cdf` choose lights by (OSPRay's
 * Light_SampleRes.weight, made exact and deterministic so pmf(point, light) can be evaluated
 * again for MIS). For an area light it is luminance(albedo * L / pi) times the cosine-weighted
 * solid angle of the light's part above the horizon, by Lambert's polygon formula after
 * clipping at the tangent plane; for a point light luminance(albedo * I / pi) cos / d^2.
 * It is 0 exactly where the light cannot contribute (behind the light's emitting side, or
 * wholly below the horizon), and never 0 elsewhere. */

#define MAX_CLIPPED 5

/* Cosine-weighted solid angle of a polygon (vertices relative to x, all above the plane
 * dot(n, v) >= 0): (1/2) sum over edges of angle(a, b) * dot(n, normalize(cross(a, b))). */
inline float polygon_projected_solid_angle(const float3 *v, int count, float3 n)
{
    float sum = 0.0f;
    for (int i = 0; i < count; ++i) {
        float3 a = normalize(v[i]);
        float3 b = normalize(v[(i + 1) % count]);
        float3 c = cross(a, b);
        float len = length(c);
        if (len > 0.0f)
            sum += atan2(len, dot(a, b)) * dot(n, c) / len;
    }
    return 0.5f * fabs(sum);
}

float light_importance(const Scene *s, const ShadingPoint *sp, int light)
{
    global const Light *L = &s->lights[light];
    float3 p = vload3(0, L->p);
    float3 x = sp->p;
    float3 n = sp->n;
    float3 c = vload3(0, L->emission) * sp->albedo * M_1_PI_F;
    float lum = luminance(c);
    if (!(lum > 0.0f))
        return 0.0f;
#ifdef HAVE_LIGHT_POINT
    if (L->type == LIGHT_POINT) {
        float3 v = p - x;
        float d2 = dot(v, v);
        float cos_s = dot(n, v) * rsqrt(d2);
        return (cos_s > 0.0f && d2 > 0.0f) ? lum * cos_s / d2 : 0.0f;
    }
#endif
    /* One-sided emitter: x must be in front of the light's plane. */
    float3 nl = vload3(0, L->n);
    if (!(dot(nl, x - p) > 0.0f))
        return 0.0f;
    float3 e1 = vload3(0, L->e1), e2 = vload3(0, L->e2);
    float3 poly[4];
    int count = 3;
    poly[0] = p - x;
    poly[1] = p + e1 - x;
    if (L->type == LIGHT_PARALLELOGRAM) {
        poly[2] = p + e1 + e2 - x;
        poly[3] = p + e2 - x;
        count = 4;
    } else {
        poly[2] = p + e2 - x;
    }
    /* Sutherland-Hodgman against the tangent plane: keep the part with dot(n, v) >= 0. */
    float3 clipped[MAX_CLIPPED];
    int m = 0;
    for (int i = 0; i < count; ++i) {
        float3 a = poly[i], b = poly[(i + 1) % count];
        float da = dot(n, a), db = dot(n, b);
        if (da >= 0.0f)
            clipped[m++] = a;
        if ((da > 0.0f && db < 0.0f) || (da < 0.0f && db > 0.0f))
            clipped[m++] = a + (b - a) * (da / (da - db));
    }
    if (m < 3)
        return 0.0f;
    /* A light seen under a small angle: Lambert's formula sums edge terms of order size/d
     * to a result of order (size/d)^2, and in float32 that cancellation leaves nothing right
     * below size/d ~ 1e-3 (a 1e-6 light came out 0, negative or off by orders of magnitude,
     * which made the estimator's variance explode). There the first-order form
     * A cos_s cos_l / d^2 at the centroid is exact to O((size/d)^2). The clipped polygon's
     * centroid and area serve both: unclipped they are the light's. */
    float3 ctr = (float3)(0.0f);
    for (int i = 0; i < m; ++i)
        ctr += clipped[i];
    ctr /= (float)m;
    float d2 = dot(ctr, ctr);
    float r2 = 0.0f;
    for (int i = 0; i < m; ++i) {
        float3 e = clipped[i] - ctr;
        r2 = fmax(r2, dot(e, e));
    }
    float w;
    if (r2 < 1e-4f * d2) {
        float3 area2 = (float3)(0.0f);   /* twice the clipped polygon's vector area */
        for (int i = 1; i + 1 < m; ++i)
            area2 += cross(clipped[i] - clipped[0], clipped[i + 1] - clipped[0]);
        float inv_d = rsqrt(d2);
        float cos_s = fmax(dot(n, ctr), 0.0f) * inv_d;
        float cos_l = fmax(-dot(nl, ctr), 0.0f) * inv_d;
        w = lum * 0.5f * length(area2) * cos_s * cos_l / d2;
    } else {
        w = lum * polygon_projected_solid_angle(clipped, m, n);
    }
    /* Part of the light is above the horizon and in front of it: it can contribute, so it
     * keeps a positive probability however small its share (else the estimator is biased). */
    return w > 0.0f ? w : FLT_MIN;
}

/* Kahan-compensated running sum: thousands of weights over many decades. */
typedef struct {
    float sum;
    float c;
} KahanSum;

inline void kahan_add(KahanSum *k, float x)
{
    float y = x - k->c;
    float t = k->sum + y;
    k->c = (t - k->sum) - y;
    k->sum = t;
}

inline float total_importance(const Scene *s, const ShadingPoint *sp)
{
    KahanSum k = {0.0f, 0.0f};
    for (int l = 0; l < s->num_lights; ++l) {
        float w = light_importance(s, sp, l);
        if (w > 0.0f)  /* as the samplers add them, so both totals are the same bits */
            kahan_add(&k, w);
    }
    return k.sum;
}

/* pmf(point, light) of a sampler that chooses lights in proportion to light_importance: the
 * same additions, in the same order, as the samplers' own totals, so the same bits. */
inline float importance_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    if (light < 0 || light >= s->num_lights)
        return 0.0f;
    float w = light_importance(s, sp, light);
    return w > 0.0f ? w / total_importance(s, sp) : 0.0f;
}
