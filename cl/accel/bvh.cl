/* BVH traversal: closest hit for camera and BSDF rays, any hit for shadow rays. The tree has
 * four children a node and packets of four triangles (manylights/accel/wide_bvh.py), so each step
 * is one float4 slab test and each leaf one float4 triangle test per packet. */

ALWAYS_INLINE float3 safe_inverse(float3 d)
{
    return (float3)(1.0f / d.x, 1.0f / d.y, 1.0f / d.z);
}

/* A leaf reference: -1 - (first_packet << WIDE_LEAF_PACKET_BITS | packets - 1). */
ALWAYS_INLINE int leaf_first_packet(int ref) { return (-1 - ref) >> WIDE_LEAF_PACKET_BITS; }
ALWAYS_INLINE int leaf_packets(int ref)
{
    return ((-1 - ref) & ((1 << WIDE_LEAF_PACKET_BITS) - 1)) + 1;
}

/* The lane of the smallest t (the first of equals, as a scalar loop keeping t < best would). */
ALWAYS_INLINE int nearest_lane(float4 t)
{
    int lane = 0;
    float best = t.s0;
    if (t.s1 < best) { best = t.s1; lane = 1; }
    if (t.s2 < best) { best = t.s2; lane = 2; }
    if (t.s3 < best) { lane = 3; }
    return lane;
}

ALWAYS_INLINE float lane_of(float4 v, int lane)
{
    return lane == 0 ? v.s0 : (lane == 1 ? v.s1 : (lane == 2 ? v.s2 : v.s3));
}

/* Closest hit in one BVH (the scene's, or the emitters' alone); hit.tri is a packet slot. */
Hit closest_hit(global const WideBVHNode *nodes, global const TrianglePacket *packets,
                int num_triangles, Ray ray)
{
    Hit hit;
    hit.t = ray.tmax;
    hit.tri = NO_HIT;
    hit.b1 = hit.b2 = 0.0f;
    if (num_triangles == 0)
        return hit;
    float3 inv_d = safe_inverse(ray.d);
    RayShear shear = ray_shear(ray.o, ray.d);
    int stack[WIDE_STACK_SIZE];
    float stack_t[WIDE_STACK_SIZE];
    int sp = 0;
    int ref = 0;
    for (;;) {
        if (ref >= 0) {
            global const WideBVHNode *nd = &nodes[ref];
            float4 enter = intersect_boxes(nd, ray.o, inv_d, ray.tmin, hit.t);
            int4 child = vload4(0, nd->child);
            int n = 0;
            int c[4];
            float t[4];
            if (enter.s0 != INFINITY) { c[n] = child.s0; t[n++] = enter.s0; }
            if (enter.s1 != INFINITY) { c[n] = child.s1; t[n++] = enter.s1; }
            if (enter.s2 != INFINITY) { c[n] = child.s2; t[n++] = enter.s2; }
            if (enter.s3 != INFINITY) { c[n] = child.s3; t[n++] = enter.s3; }
            if (n == 1) {          /* one child hit: on to it, nothing pushed */
                ref = c[0];
                continue;
            }
            if (n > 1) {
                /* Visit the nearest next; push the others farthest first (insertion into
                 * the stack top, kept in decreasing distance). */
                int near = 0;
                for (int i = 1; i < n; ++i)
                    near = t[i] < t[near] ? i : near;
                int base = sp;
                for (int i = 0; i < n; ++i) {
                    if (i == near)
                        continue;
                    int j = sp;
                    while (j > base && stack_t[j - 1] < t[i]) {
                        stack[j] = stack[j - 1];
                        stack_t[j] = stack_t[j - 1];
                        --j;
                    }
                    stack[j] = c[i];
                    stack_t[j] = t[i];
                    ++sp;
                }
                ref = c[near];
                continue;
            }
        } else {
            int p0 = leaf_first_packet(ref), np = leaf_packets(ref);
            for (int p = p0; p < p0 + np; ++p) {
                float4 v, w, det;
                float4 t = intersect_packet(&packets[p], &shear, ray.tmin, hit.t, &v, &w, &det);
                int lane = nearest_lane(t);
                float tl = lane_of(t, lane);
                if (tl != INFINITY) {
                    float d = lane_of(det, lane);
                    hit.t = tl;
                    hit.tri = 4 * p + lane;
                    hit.b1 = lane_of(v, lane) / d;
                    hit.b2 = lane_of(w, lane) / d;
                }
            }
        }
        /* Pop, skipping what the closest hit found since the push already rules out. */
        do {
            if (sp == 0)
                return hit;
            --sp;
        } while (stack_t[sp] > hit.t);
        ref = stack[sp];
    }
}

Hit intersect_closest(const Scene *s, Ray ray)
{
    return closest_hit(s->nodes, s->tri_packets, s->num_triangles, ray);
}

/* True when anything lies on the ray strictly between tmin and tmax. */
bool occluded(const Scene *s, Ray ray)
{
    if (s->num_triangles == 0)
        return false;
    float3 inv_d = safe_inverse(ray.d);
    RayShear shear = ray_shear(ray.o, ray.d);
    int stack[WIDE_STACK_SIZE];
    int sp = 0;
    stack[sp++] = 0;
    while (sp > 0) {
        int ref = stack[--sp];
        if (ref >= 0) {
            global const WideBVHNode *nd = &s->nodes[ref];
            float4 enter = intersect_boxes(nd, ray.o, inv_d, ray.tmin, ray.tmax);
            int4 child = vload4(0, nd->child);
            if (enter.s0 != INFINITY) stack[sp++] = child.s0;
            if (enter.s1 != INFINITY) stack[sp++] = child.s1;
            if (enter.s2 != INFINITY) stack[sp++] = child.s2;
            if (enter.s3 != INFINITY) stack[sp++] = child.s3;
        } else {
            int p0 = leaf_first_packet(ref), np = leaf_packets(ref);
            for (int p = p0; p < p0 + np; ++p) {
                float4 v, w, det;
                float4 t = intersect_packet(&s->tri_packets[p], &shear, ray.tmin, ray.tmax, &v, &w, &det);
                if (any(t != (float4)(INFINITY)))
                    return true;
            }
        }
    }
    return false;
}
