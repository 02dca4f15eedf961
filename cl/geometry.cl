/* Watertight ray-triangle intersection (Woop, Benthin and Wald 2013, as pbrt-v4): the ray is
 * sheared to look down +z and the three edge functions are evaluated in 2D. Two triangles
 * sharing an edge compute that edge's function from the same operands, so one is exactly
 * the negation of the other and a ray cannot slip between them (Moller-Trumbore's float32
 * barycentrics err by ~|o - v0| / edge x 1e-7 and let about one shadow ray in 10^6 through
 * the diagonal of a box's face). FP_CONTRACT OFF keeps a fused multiply-add from rounding
 * one side of an edge differently. A ray through an edge or vertex hits every triangle
 * there (zeros pass the sign test). */

inline float3 tri_vertex(global const float *verts, int tri, int k)
{
    return vload3(tri * 3 + k, verts);
}

typedef struct {
    int kx, ky, kz;
    float sx, sy, sz;
} RayShear;

inline RayShear ray_shear(float3 d)
{
    RayShear r;
    float ax = fabs(d.x), ay = fabs(d.y), az = fabs(d.z);
    r.kz = ax > ay ? (ax > az ? 0 : 2) : (ay > az ? 1 : 2);
    r.kx = r.kz == 2 ? 0 : r.kz + 1;
    r.ky = r.kx == 2 ? 0 : r.kx + 1;
    float dz = r.kz == 0 ? d.x : (r.kz == 1 ? d.y : d.z);
    if (dz < 0.0f) {  /* keep the winding: swap x and y when looking down -z */
        int k = r.kx;
        r.kx = r.ky;
        r.ky = k;
    }
    float dx = r.kx == 0 ? d.x : (r.kx == 1 ? d.y : d.z);
    float dy = r.ky == 0 ? d.x : (r.ky == 1 ? d.y : d.z);
    r.sx = dx / dz;
    r.sy = dy / dz;
    r.sz = 1.0f / dz;
    return r;
}

inline float component(float3 v, int k)
{
    return k == 0 ? v.x : (k == 1 ? v.y : v.z);
}

/* Returns t in (tmin, tmax) or -1; *b1, *b2 are the barycentrics of v1 and v2. */
inline float intersect_triangle(float3 o, const RayShear *r, float3 v0, float3 v1, float3 v2,
                                float tmin, float tmax, float *b1, float *b2)
{
    #pragma OPENCL FP_CONTRACT OFF
    float3 a = v0 - o, b = v1 - o, c = v2 - o;
    float az = component(a, r->kz), bz = component(b, r->kz), cz = component(c, r->kz);
    float ax = component(a, r->kx) - r->sx * az, ay = component(a, r->ky) - r->sy * az;
    float bx = component(b, r->kx) - r->sx * bz, by = component(b, r->ky) - r->sy * bz;
    float cx = component(c, r->kx) - r->sx * cz, cy = component(c, r->ky) - r->sy * cz;
    float u = cx * by - cy * bx;
    float v = ax * cy - ay * cx;
    float w = bx * ay - by * ax;
    if ((u < 0.0f || v < 0.0f || w < 0.0f) && (u > 0.0f || v > 0.0f || w > 0.0f))
        return -1.0f;
    float det = u + v + w;
    if (det == 0.0f)
        return -1.0f;
    float t = (u * (r->sz * az) + v * (r->sz * bz) + w * (r->sz * cz)) / det;
    if (!(t > tmin && t < tmax))
        return -1.0f;
    *b1 = v / det;
    *b2 = w / det;
    return t;
}

inline float3 triangle_normal(float3 v0, float3 v1, float3 v2)
{
    return normalize(cross(v1 - v0, v2 - v0));
}

/* Slab test; inv_d may hold infinities (axis-parallel rays), which the min/max handle. The
 * far distances are scaled up by 1 + 2 gamma(3) (pbrt-v4, after Ize 2013) so rounding never
 * rejects a box that the ray does cross: triangles lie on their node's faces (a box around a
 * planar face has no thickness), and a ray that hits such a triangle near an edge could
 * otherwise miss the box, and leak through a closed surface. */
inline float intersect_box(float3 o, float3 inv_d, float3 bmin, float3 bmax, float tmin, float tmax)
{
    float3 t0 = (bmin - o) * inv_d;
    float3 t1 = (bmax - o) * inv_d;
    float3 lo = fmin(t0, t1);
    float3 hi = fmax(t0, t1) * (1.0f + 2.0f * 3.0f * 0x1.0p-24f / (1.0f - 3.0f * 0x1.0p-24f));
    float enter = fmax(fmax(lo.x, lo.y), fmax(lo.z, tmin));
    float leave = fmin(fmin(hi.x, hi.y), fmin(hi.z, tmax));
    return enter <= leave ? enter : INFINITY;
}
