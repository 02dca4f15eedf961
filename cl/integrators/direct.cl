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
#ifdef EMITTER_BVH
    /* Only emission found by this ray counts, so look for the nearest emitter first, in the
     * emitters' own BVH, and test the scene for anything in front of it only when there is
     * one: the same answer as the scene's closest hit (bar exact ties), but most BSDF rays
     * never come near a light and stop after a few boxes. */
    Hit he = closest_hit(s->emitter_nodes, s->emitter_packets, s->num_emitter_triangles, r);
    if (he.tri == NO_HIT)
        return L;
    light = s->emitter_light[he.tri];
    r.tmax = he.t;
    if (occluded(s, r))
        return L;
#else
    /* Nearly every triangle emits (manylights.renderer.program.EMITTER_BVH_MAX_SHARE): the emitters'
     * BVH would be the scene's, so one closest hit. */
    Hit he = intersect_closest(s, r);
    if (he.tri == NO_HIT)
        return L;
    light = s->tri_light[he.tri];
    if (light == NO_LIGHT)
        return L;
#endif
    global const Light *hl = &s->lights[light];
    if (!(dot(vload3(0, hl->n), -wi) > 0.0f))
        return L;
    /* f cos / pdf = albedo for a cosine-sampled Lambertian direction. */
    L += sp.albedo * vload3(0, hl->emission) * bsdf_hit_weight(s, &sp, light, wi, he.t, pdf);
#endif
    return L;
}
