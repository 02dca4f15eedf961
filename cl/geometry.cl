/* Ray-triangle intersection (Moller-Trumbore). Returns t in (tmin, tmax) or -1.
 * The barycentric bounds are widened by BARY_EPS: two triangles sharing an edge (the
 * diagonal of a quad, the edges of a closed box) must not both miss a ray that crosses the
 * edge, which rounding otherwise lets about one ray in 10^6 do, lighting the inside of a
 * closed box. The price is hits up to 1e-6 of a triangle's size outside its edges. */

#define BARY_EPS 1e-6f

inline float3 tri_vertex(global const float *verts, int tri, int k)
{
    return vload3(tri * 3 + k, verts);
}

inline float intersect_triangle(float3 o, float3 d, float3 v0, float3 v1, float3 v2,
                                float tmin, float tmax, float *b1, float *b2)
{
    float3 e1 = v1 - v0;
    float3 e2 = v2 - v0;
    float3 pv = cross(d, e2);
    float det = dot(e1, pv);
    /* det == 0: the ray is parallel to the plane (either side counts: shapes occlude both ways). */
    if (det == 0.0f)
        return -1.0f;
    float inv = 1.0f / det;
    float3 tv = o - v0;
    float u = dot(tv, pv) * inv;
    if (u < -BARY_EPS || u > 1.0f + BARY_EPS)
        return -1.0f;
    float3 qv = cross(tv, e1);
    float v = dot(d, qv) * inv;
    if (v < -BARY_EPS || u + v > 1.0f + BARY_EPS)
        return -1.0f;
    float t = dot(e2, qv) * inv;
    if (!(t > tmin && t < tmax))
        return -1.0f;
    *b1 = u;
    *b2 = v;
    return t;
}

inline float3 triangle_normal(float3 v0, float3 v1, float3 v2)
{
    return normalize(cross(v1 - v0, v2 - v0));
}

/* Slab test; inv_d may hold infinities (axis-parallel rays), which the min/max handle. */
inline float intersect_box(float3 o, float3 inv_d, float3 bmin, float3 bmax, float tmin, float tmax)
{
    float3 t0 = (bmin - o) * inv_d;
    float3 t1 = (bmax - o) * inv_d;
    float3 lo = fmin(t0, t1);
    float3 hi = fmax(t0, t1);
    float enter = fmax(fmax(lo.x, lo.y), fmax(lo.z, tmin));
    float leave = fmin(fmin(hi.x, hi.y), fmin(hi.z, tmax));
    return enter <= leave ? enter : INFINITY;
}
