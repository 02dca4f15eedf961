/* direct: emission seen from the camera plus direct light at the first hit: next-event
 * estimation with the chosen estimator and, with MIS, one BSDF sample weighted against it. */

float3 radiance(const Scene *s, Ray ray, Rng *rng, Counters *counters)
{
    Hit h = intersect_closest(s, ray);
    if (h.tri == NO_HIT)
        return (float3)(0.0f);
    int light;
    float3 L = hit_emission(s, h, -ray.d, &light);
#ifdef HIDE_EMITTERS
    L = (float3)(0.0f);
#endif
    ShadingPoint sp;
    if (!shading_point(s, ray, h, &sp))
        return L;
    L += next_event(s, &sp, rng, counters);
#ifdef MIS
    float pdf;
    float3 wi = sample_lambert(&sp, rng_next2(rng), &pdf);
    if (!(pdf > 0.0f))
        return L;
    Ray r;
    r.o = sp.p + sp.n * ray_epsilon(sp.p);
    r.d = wi;
    r.tmin = 0.0f;
    r.tmax = INFINITY;
    Hit h2 = intersect_closest(s, r);
    if (h2.tri == NO_HIT)
        return L;
    float3 Le = hit_emission(s, h2, -wi, &light);
    if (light != NO_LIGHT) {
        /* f cos / pdf = albedo for a cosine-sampled Lambertian direction. */
        L += sp.albedo * Le * bsdf_hit_weight(s, &sp, light, wi, h2.t, pdf);
    }
#endif
    return L;
}
