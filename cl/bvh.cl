/* BVH traversal: closest hit for camera rays, any hit for shadow rays. The tree is built on the
 * host (manylights/bvh.py); children are adjacent, the nearer one is visited first. */

#define BVH_STACK_SIZE 64

inline float3 safe_inverse(float3 d)
{
    return (float3)(1.0f / d.x, 1.0f / d.y, 1.0f / d.z);
}

Hit intersect_closest(const Scene *s, Ray ray)
{
    Hit hit;
    hit.t = ray.tmax;
    hit.tri = NO_HIT;
    hit.b1 = hit.b2 = 0.0f;
    if (s->num_triangles == 0)
        return hit;
    float3 inv_d = safe_inverse(ray.d);
    RayShear shear = ray_shear(ray.d);
    int stack[BVH_STACK_SIZE];
    int sp = 0;
    int node = 0;
    if (intersect_box(ray.o, inv_d, vload3(0, s->nodes[0].bmin), vload3(0, s->nodes[0].bmax),
                      ray.tmin, hit.t) == INFINITY)
        return hit;
    for (;;) {
        global const BVHNode *nd = &s->nodes[node];
        if (nd->count > 0) {
            for (int i = nd->first; i < nd->first + nd->count; ++i) {
                float b1, b2;
                float t = intersect_triangle(ray.o, &shear, tri_vertex(s->tri_verts, i, 0),
                                             tri_vertex(s->tri_verts, i, 1),
                                             tri_vertex(s->tri_verts, i, 2), ray.tmin, hit.t,
                                             &b1, &b2);
                if (t > 0.0f) {
                    hit.t = t;
                    hit.tri = i;
                    hit.b1 = b1;
                    hit.b2 = b2;
                }
            }
        } else {
            int a = nd->first, b = nd->first + 1;
            global const BVHNode *na = &s->nodes[a];
            global const BVHNode *nb = &s->nodes[b];
            float ta = intersect_box(ray.o, inv_d, vload3(0, na->bmin), vload3(0, na->bmax), ray.tmin, hit.t);
            float tb = intersect_box(ray.o, inv_d, vload3(0, nb->bmin), vload3(0, nb->bmax), ray.tmin, hit.t);
            if (ta != INFINITY && tb != INFINITY) {
                if (tb < ta) { int x = a; a = b; b = x; }
                stack[sp++] = b;
                node = a;
                continue;
            }
            if (ta != INFINITY) { node = a; continue; }
            if (tb != INFINITY) { node = b; continue; }
        }
        /* Pop, skipping nodes that the hit found since they were pushed already rules out. */
        for (;;) {
            if (sp == 0)
                return hit;
            node = stack[--sp];
            global const BVHNode *np = &s->nodes[node];
            if (intersect_box(ray.o, inv_d, vload3(0, np->bmin), vload3(0, np->bmax), ray.tmin, hit.t) != INFINITY)
                break;
        }
    }
}

/* True when anything lies on the ray strictly between tmin and tmax. */
bool occluded(const Scene *s, Ray ray)
{
    if (s->num_triangles == 0)
        return false;
    float3 inv_d = safe_inverse(ray.d);
    RayShear shear = ray_shear(ray.d);
    int stack[BVH_STACK_SIZE];
    int sp = 0;
    stack[sp++] = 0;
    while (sp > 0) {
        global const BVHNode *nd = &s->nodes[stack[--sp]];
        if (intersect_box(ray.o, inv_d, vload3(0, nd->bmin), vload3(0, nd->bmax), ray.tmin, ray.tmax) == INFINITY)
            continue;
        if (nd->count > 0) {
            for (int i = nd->first; i < nd->first + nd->count; ++i) {
                float b1, b2;
                if (intersect_triangle(ray.o, &shear, tri_vertex(s->tri_verts, i, 0),
                                       tri_vertex(s->tri_verts, i, 1), tri_vertex(s->tri_verts, i, 2),
                                       ray.tmin, ray.tmax, &b1, &b2) > 0.0f)
                    return true;
            }
        } else {
            stack[sp++] = nd->first + 1;
            stack[sp++] = nd->first;
        }
    }
    return false;
}
