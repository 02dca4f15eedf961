/* Benchmark entry points: trace a buffer of rays with the renderer's own traversal
 * (intersect_closest and occluded from accel/bvh.cl), nothing else, so the ray throughput measured
 * is the renderer's and can be set beside another tracer's on the very same rays.
 * Assembled after the COMMON_HEAD files up to accel/bvh.cl (driver/kernels.py); used by
 * benchmarks/ray_throughput.py and tests/test_benchmarks.py. */

/* One ray as the host writes it (mirrored by RAY_RECORD_DTYPE in ray_throughput.py). */
typedef struct {
    float o[3];
    float tmin;
    float d[3];
    float tmax;
} RayRecord;

/* The Scene as accel/bvh.cl sees it; only the geometry is set: these kernels shade nothing. */
inline Scene geometry_scene(global const TrianglePacket *tri_packets, global const int *tri_material,
                            global const int *tri_light, global const WideBVHNode *nodes,
                            int num_triangles)
{
    Scene s;
    s.tri_packets = tri_packets;
    s.tri_material = tri_material;
    s.tri_light = tri_light;
    s.nodes = nodes;
    s.materials = 0;
    s.lights = 0;
    s.alias = 0;
    s.tree = 0;
    s.tree_trails = 0;
    s.cdf = 0;
    s.emitter_packets = 0;
    s.emitter_nodes = 0;
    s.emitter_light = 0;
    s.num_emitter_triangles = 0;
    s.num_triangles = num_triangles;
    s.num_lights = 0;
    return s;
}

inline Ray load_ray(global const RayRecord *rays, uint i)
{
    Ray r;
    r.o = vload3(0, rays[i].o);
    r.d = vload3(0, rays[i].d);
    r.tmin = rays[i].tmin;
    r.tmax = rays[i].tmax;
    return r;
}

/* Closest hit: t_out[i] its distance (INFINITY on a miss), tri_out[i] the triangle's packet
 * slot (NO_HIT on a miss). */
kernel void trace_closest(global const TrianglePacket *tri_packets, global const int *tri_material,
                          global const int *tri_light, global const WideBVHNode *nodes,
                          int num_triangles, global const RayRecord *rays, uint num_rays,
                          global float *t_out, global int *tri_out)
{
    uint i = get_global_id(0);
    if (i >= num_rays)
        return;
    Scene s = geometry_scene(tri_packets, tri_material, tri_light, nodes, num_triangles);
    Hit h = intersect_closest(&s, load_ray(rays, i));
    t_out[i] = h.tri == NO_HIT ? INFINITY : h.t;
    tri_out[i] = h.tri;
}

/* Any hit: occluded_out[i] is 1 when something lies on ray i between tmin and tmax. */
kernel void trace_occluded(global const TrianglePacket *tri_packets, global const int *tri_material,
                           global const int *tri_light, global const WideBVHNode *nodes,
                           int num_triangles, global const RayRecord *rays, uint num_rays,
                           global uchar *occluded_out)
{
    uint i = get_global_id(0);
    if (i >= num_rays)
        return;
    Scene s = geometry_scene(tri_packets, tri_material, tri_light, nodes, num_triangles);
    occluded_out[i] = occluded(&s, load_ray(rays, i)) ? 1 : 0;
}
