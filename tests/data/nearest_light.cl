/* nearest: a toy light sampler, kept to show what adding an estimator takes
 * (tests/lights/test_new_estimator.py registers it at run time with this file as its source).
 * With probability NEAREST_SHARE it takes the light whose centre is nearest the shading point,
 * otherwise a light chosen uniformly:
 *     pmf(l) = NEAREST_SHARE [l == nearest] + (1 - NEAREST_SHARE) / N,
 * positive for every light while NEAREST_SHARE < 1, so the estimator is unbiased; with
 * NEAREST_SHARE = 1 it is not (the test's biased control). O(N) per call. */

#ifndef NEAREST_SHARE
#define NEAREST_SHARE 0.5f
#endif

inline float3 nearest_centre(global const Light *L)
{
    float3 p = vload3(0, L->p);
    if (L->type == LIGHT_POINT)
        return p;
    float3 e = vload3(0, L->e1) + vload3(0, L->e2);
    return p + e * (L->type == LIGHT_TRIANGLE ? (1.0f / 3.0f) : 0.5f);
}

/* The light whose centre is nearest x (the first of equals); NO_LIGHT when there is none. */
inline int nearest_light(const Scene *s, float3 x)
{
    int best = NO_LIGHT;
    float best_d2 = INFINITY;
    for (int l = 0; l < s->num_lights; ++l) {
        float3 v = nearest_centre(&s->lights[l]) - x;
        float d2 = dot(v, v);
        if (d2 < best_d2) {
            best_d2 = d2;
            best = l;
        }
    }
    return best;
}

float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    int n = s->num_lights;
    if (light < 0 || light >= n)
        return 0.0f;
    float p = (1.0f - NEAREST_SHARE) / (float)n;
    return light == nearest_light(s, sp->p) ? p + NEAREST_SHARE : p;
}

/* A uniform index from the 48 bits of u, then the bits it left (an independent uniform, on a
 * 2^-24 grid) choose between it and the nearest light: what is chosen has the pmf's
 * probabilities, and the pmf returned is light_sampler_pmf's, bit for bit. */
LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    LightChoice c;
    c.light = NO_LIGHT;
    c.pmf = 0.0f;
    int n = s->num_lights;
    if (n == 0)
        return c;
    float rest;
    int l = (int)uniform_index(u, (uint)n, &rest);
    c.light = rest < NEAREST_SHARE ? nearest_light(s, sp->p) : l;
    c.pmf = light_sampler_pmf(s, sp, c.light);
    return c;
}
