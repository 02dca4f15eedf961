/* Sampling a point on one light as seen from a shading point x. Area lights are sampled
 * uniformly by area and the density converted to solid angle, pdf = d^2 / (A cos theta_l);
 * point lights are deltas (pdf reported as 1, delta set). Only the light types the scene has
 * are compiled (HAVE_LIGHT_*). */

typedef struct {
    float3 wi;     /* unit direction from x towards the light point */
    float dist;    /* distance from x to the light point */
    float3 Li;     /* radiance arriving at x along wi (intensity / d^2 for a point light) */
    float pdf;     /* solid-angle density of wi; 0 means no usable sample */
    int delta;
    int dropped;   /* why a sample that could have carried light has pdf 0: DROPPED_* */
} LightSample;

inline LightSample sample_area_point(global const Light *L, float3 x, float3 y)
{
    LightSample ls;
    ls.delta = 0;
    ls.pdf = 0.0f;
    ls.dropped = DROPPED_NONE;
    ls.Li = (float3)(0.0f);
    float3 v = y - x;
    float d2 = dot(v, v);
    ls.dist = sqrt(d2);
    ls.wi = (float3)(0.0f, 0.0f, 1.0f);
    if (!(d2 > 0.0f)) {
        ls.dropped = DROPPED_ZERO_DISTANCE;
        return ls;
    }
    ls.wi = v / ls.dist;
    float cos_l = -dot(vload3(0, L->n), ls.wi);
    /* The light emits on its normal side only: from behind or edge-on it carries nothing. */
    if (!(cos_l > 0.0f))
        return ls;
    float pdf = d2 / (L->area * cos_l);
    if (!isfinite(pdf)) {
        ls.dropped = DROPPED_INFINITE_PDF;
        return ls;
    }
    ls.pdf = pdf;
    ls.Li = vload3(0, L->emission);
    return ls;
}

LightSample sample_light(global const Light *L, float3 x, float2 u)
{
    int type = L->type;
    float3 p = vload3(0, L->p);
#ifdef HAVE_LIGHT_PARALLELOGRAM
    if (type == LIGHT_PARALLELOGRAM)
        return sample_area_point(L, x, p + u.x * vload3(0, L->e1) + u.y * vload3(0, L->e2));
#endif
#ifdef HAVE_LIGHT_TRIANGLE
    if (type == LIGHT_TRIANGLE) {
        /* Uniform on the triangle: the square-root warp of the unit square. */
        float su = sqrt(u.x);
        return sample_area_point(L, x, p + su * (1.0f - u.y) * vload3(0, L->e1) + su * u.y * vload3(0, L->e2));
    }
#endif
    LightSample ls;
    ls.pdf = 0.0f;
    ls.delta = 0;
    ls.dropped = DROPPED_NONE;
    ls.Li = (float3)(0.0f);
    ls.dist = 0.0f;
    ls.wi = (float3)(0.0f, 0.0f, 1.0f);
#ifdef HAVE_LIGHT_POINT
    if (type == LIGHT_POINT) {
        float3 v = p - x;
        float d2 = dot(v, v);
        ls.delta = 1;
        if (!(d2 > 0.0f)) {
            ls.dropped = DROPPED_ZERO_DISTANCE;
            return ls;
        }
        ls.dist = sqrt(d2);
        ls.wi = v / ls.dist;
        ls.Li = vload3(0, L->emission) / d2;
        if (!isfinite(ls.Li.x + ls.Li.y + ls.Li.z)) {
            ls.Li = (float3)(0.0f);
            ls.dropped = DROPPED_INFINITE_PDF;
            return ls;
        }
        ls.pdf = 1.0f;
    }
#endif
    return ls;
}

/* Solid-angle density with which sample_light picks the point y (hit by a ray from x along
 * wi at distance dist) on area light L; 0 where L does not emit towards x, and 0 where it
 * overflows, as sample_light drops those samples (so the BSDF strategy alone covers them). */
inline float area_light_pdf(global const Light *L, float3 wi, float dist)
{
    float cos_l = -dot(vload3(0, L->n), wi);
    if (!(cos_l > 0.0f))
        return 0.0f;
    float pdf = dist * dist / (L->area * cos_l);
    return isfinite(pdf) ? pdf : 0.0f;
}

inline float luminance(float3 c)
{
    return 0.2126f * c.x + 0.7152f * c.y + 0.0722f * c.z;
}
