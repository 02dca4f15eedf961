/* Watertight ray-triangle intersection (Woop, Benthin and Wald 2013, as pbrt-v4): the ray is
 * sheared to look down +z and the three edge functions are evaluated in 2D. Two triangles
 * sharing an edge compute that edge's function from the same operands, so one is exactly
 * the negation of the other and a ray cannot slip between them (Moller-Trumbore's float32
 * barycentrics err by ~|o - v0| / edge x 1e-7 and let about one shadow ray in 10^6 through
 * the diagonal of a box's face). FP_CONTRACT OFF keeps a fused multiply-add from rounding
 * one side of an edge differently. A ray through an edge or vertex hits every triangle
 * there (zeros pass the sign test). */

/* Vertex k of triangle `tri` (slot 4 * packet + lane). */
ALWAYS_INLINE float3 tri_vertex(global const TrianglePacket *packets, int tri, int k)
{
    global const TrianglePacket *p = &packets[tri >> 2];
    int lane = tri & 3;
    return (float3)(p->v[k][0][lane], p->v[k][1][lane], p->v[k][2][lane]);
}

/* The ray in the sheared frame: its axes permuted so that it looks down +z (kz is the
 * direction's largest component), and the shear that maps it onto +z. */
typedef struct {
    int kx, ky, kz;
    float sx, sy, sz;
    float ox, oy, oz;  /* the origin's kx, ky, kz components */
} RayShear;

ALWAYS_INLINE float component(float3 v, int k)
{
    return k == 0 ? v.x : (k == 1 ? v.y : v.z);
}

ALWAYS_INLINE RayShear ray_shear(float3 o, float3 d)
{
    RayShear r;
    float ax = fabs(d.x), ay = fabs(d.y), az = fabs(d.z);
    r.kz = ax > ay ? (ax > az ? 0 : 2) : (ay > az ? 1 : 2);
    r.kx = r.kz == 2 ? 0 : r.kz + 1;
    r.ky = r.kx == 2 ? 0 : r.kx + 1;
    float dz = component(d, r.kz);
    if (dz < 0.0f) {  /* keep the winding: swap x and y when looking down -z */
        int k = r.kx;
        r.kx = r.ky;
        r.ky = k;
    }
    r.sx = component(d, r.kx) / dz;
    r.sy = component(d, r.ky) / dz;
    r.sz = 1.0f / dz;
    r.ox = component(o, r.kx);
    r.oy = component(o, r.ky);
    r.oz = component(o, r.kz);
    return r;
}

/* The four triangles of a packet against one ray: returns each lane's t where it hits in
 * (tmin, tmax), else INFINITY; *u, *v, *w are the unnormalised barycentrics (of v0, v1, v2)
 * and *det their sum. Per lane, exactly the scalar test's operations in the same order. */
ALWAYS_INLINE float4 intersect_packet(global const TrianglePacket *p, const RayShear *r, float tmin,
                               float tmax, float4 *v_out, float4 *w_out, float4 *det_out)
{
    #pragma OPENCL FP_CONTRACT OFF
    float4 az = vload4(0, p->v[0][r->kz]) - r->oz;
    float4 bz = vload4(0, p->v[1][r->kz]) - r->oz;
    float4 cz = vload4(0, p->v[2][r->kz]) - r->oz;
    float4 ax = (vload4(0, p->v[0][r->kx]) - r->ox) - r->sx * az;
    float4 ay = (vload4(0, p->v[0][r->ky]) - r->oy) - r->sy * az;
    float4 bx = (vload4(0, p->v[1][r->kx]) - r->ox) - r->sx * bz;
    float4 by = (vload4(0, p->v[1][r->ky]) - r->oy) - r->sy * bz;
    float4 cx = (vload4(0, p->v[2][r->kx]) - r->ox) - r->sx * cz;
    float4 cy = (vload4(0, p->v[2][r->ky]) - r->oy) - r->sy * cz;
    float4 u = cx * by - cy * bx;
    float4 v = ax * cy - ay * cx;
    float4 w = bx * ay - by * ax;
    int4 outside = ((u < 0.0f) | (v < 0.0f) | (w < 0.0f)) & ((u > 0.0f) | (v > 0.0f) | (w > 0.0f));
    float4 det = u + v + w;
    float4 t = (u * (r->sz * az) + v * (r->sz * bz) + w * (r->sz * cz)) / det;
    int4 hit = ~outside & (det != 0.0f) & (t > tmin) & (t < tmax);
    *v_out = v;
    *w_out = w;
    *det_out = det;
    return select((float4)(INFINITY), t, hit);
}

ALWAYS_INLINE float3 triangle_normal(float3 v0, float3 v1, float3 v2)
{
    return normalize(cross(v1 - v0, v2 - v0));
}

/* Slab test of a node's four child boxes; inv_d may hold infinities (axis-parallel rays),
 * which the min/max handle. The far distances are scaled up by 1 + 2 gamma(3) (pbrt-v4, after
 * Ize 2013) so rounding never rejects a box that the ray does cross: triangles lie on their
 * node's faces (a box around a planar face has no thickness), and a ray that hits such a
 * triangle near an edge could otherwise miss the box, and leak through a closed surface.
 * Returns each child's entry distance, INFINITY where it is missed or absent. */
ALWAYS_INLINE float4 intersect_boxes(global const WideBVHNode *nd, float3 o, float3 inv_d, float tmin,
                              float tmax)
{
    const float widen = 1.0f + 2.0f * 3.0f * 0x1.0p-24f / (1.0f - 3.0f * 0x1.0p-24f);
    float4 tx0 = (vload4(0, nd->bounds[0][0]) - o.x) * inv_d.x;
    float4 tx1 = (vload4(0, nd->bounds[0][1]) - o.x) * inv_d.x;
    float4 ty0 = (vload4(0, nd->bounds[1][0]) - o.y) * inv_d.y;
    float4 ty1 = (vload4(0, nd->bounds[1][1]) - o.y) * inv_d.y;
    float4 tz0 = (vload4(0, nd->bounds[2][0]) - o.z) * inv_d.z;
    float4 tz1 = (vload4(0, nd->bounds[2][1]) - o.z) * inv_d.z;
    float4 enter = fmax(fmax(fmin(tx0, tx1), fmin(ty0, ty1)), fmax(fmin(tz0, tz1), (float4)(tmin)));
    float4 leave = fmin(fmin(fmax(tx0, tx1) * widen, fmax(ty0, ty1) * widen),
                        fmin(fmax(tz0, tz1) * widen, (float4)(tmax)));
    int4 present = vload4(0, nd->child) != (int4)(EMPTY_CHILD);
    return select((float4)(INFINITY), enter, present & (enter <= leave));
}