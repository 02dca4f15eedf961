/* direct: emission seen from the camera plus next-event estimation at the first hit. */

float3 radiance(const Scene *s, Ray ray, Rng *rng, uint *shadow_rays)
{
    Hit h = intersect_closest(s, ray);
    if (h.tri == NO_HIT)
        return (float3)(0.0f);
    float3 v0 = tri_vertex(s->tri_verts, h.tri, 0);
    float3 v1 = tri_vertex(s->tri_verts, h.tri, 1);
    float3 v2 = tri_vertex(s->tri_verts, h.tri, 2);
    ShadingPoint sp;
    /* From the barycentrics rather than o + t d: closer to the surface in float32. */
    sp.p = v0 + h.b1 * (v1 - v0) + h.b2 * (v2 - v0);
    sp.n = triangle_normal(v0, v1, v2);
    sp.wo = -ray.d;
    float3 L = (float3)(0.0f);
#ifndef HIDE_EMITTERS
    int li = s->tri_light[h.tri];
    if (li != NO_LIGHT && dot(vload3(0, s->lights[li].n), sp.wo) > 0.0f)
        L += vload3(0, s->lights[li].emission);
#endif
    sp.material = s->tri_material[h.tri];
    global const Material *m = &s->materials[sp.material];
    if (m->twosided && dot(sp.n, sp.wo) < 0.0f)
        sp.n = -sp.n;
    /* One-sided Lambertian: nothing is reflected towards the back side. */
    if (!(dot(sp.n, sp.wo) > 0.0f))
        return L;
    sp.albedo = vload3(0, m->reflectance);
    return L + estimate_direct(s, &sp, rng, shadow_rays);
}
