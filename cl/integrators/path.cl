/* path: unidirectional path tracing with next-event estimation at every vertex (the chosen
 * estimator), cosine-sampled Lambertian continuation, Russian roulette from RR_DEPTH on.
 * MAX_DEPTH follows Mitsuba: the longest path has MAX_DEPTH segments (-1: unbounded;
 * 1: emitters seen directly; 2: direct light only). */

float3 radiance(const Scene *s, Ray ray, Rng *rng, Counters *counters)
{
    float3 L = (float3)(0.0f);
    float3 beta = (float3)(1.0f);
    ShadingPoint prev;
    float prev_pdf = 0.0f;
    for (int depth = 1;; ++depth) {
        Hit h = intersect_closest(s, ray);
        if (h.tri == NO_HIT)
            break;
        int light;
        float3 Le = hit_emission(s, h, -ray.d, &light);
        if (light != NO_LIGHT) {
            if (depth == 1) {
#ifndef HIDE_EMITTERS
                L += Le;
#endif
            } else {
#ifdef MIS
                L += beta * Le * bsdf_hit_weight(s, &prev, light, ray.d, h.t, prev_pdf);
#endif
                /* Without MIS, next-event estimation at the previous vertex already counted
                 * this light: adding it again would count it twice. */
            }
        }
        if (MAX_DEPTH >= 0 && depth >= MAX_DEPTH)
            break;
        ShadingPoint sp;
        if (!shading_point(s, ray, h, &sp))
            break;
        L += beta * next_event(s, &sp, rng, counters);
#ifndef MIS
        if (MAX_DEPTH >= 0 && depth + 1 >= MAX_DEPTH)
            break;  /* the next vertex could only add emission, which MIS-off ignores */
#endif
        float pdf;
        float3 wi = sample_lambert(&sp, rng_next2(rng), &pdf);
        if (!(pdf > 0.0f))
            break;
        beta *= sp.albedo;  /* f cos / pdf for a cosine-sampled Lambertian direction */
        if (depth >= RR_DEPTH) {
            float q = fmin(fmax(fmax(beta.x, beta.y), beta.z), 0.95f);
            if (!(rng_next(rng) < q))
                break;
            beta /= q;
        }
        if (!(beta.x > 0.0f || beta.y > 0.0f || beta.z > 0.0f))
            break;
        prev = sp;
        prev_pdf = pdf;
        ray.o = sp.p + sp.n * ray_epsilon(sp.p);
        ray.d = wi;
        ray.tmin = 0.0f;
        ray.tmax = INFINITY;
    }
    return L;
}
