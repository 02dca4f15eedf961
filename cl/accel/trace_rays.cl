/* Benchmark entry points: trace a buffer of rays with the renderer's own traversal
 * (intersect_closest and occluded from accel/bvh.cl), nothing else, so the ray throughput measured
 * is the renderer's and can be set beside another tracer's on the very same rays.
 * Assembled after the COMMON_HEAD files up to accel/bvh.cl (benchmarks/ray_throughput.py's
 * trace_program_files); used by benchmarks/ray_throughput.py and tests/benchmarks. The scene
 * parameters are GEOMETRY_SCENE_PARAMS of the generated header
 * (manylights.renderer.scene_params.GEOMETRY_VIEW): tri_packets, tri_material, tri_light,
 * nodes, num_triangles, in that order. */

/* One ray as the host writes it (mirrored by RAY_RECORD_DTYPE in ray_throughput.py). */
typedef struct {
    float o[3];
    float tmin;
    float d[3];
    float tmax;
} RayRecord;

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
kernel void trace_closest(GEOMETRY_SCENE_PARAMS, global const RayRecord *rays, uint num_rays,
                          global float *t_out, global int *tri_out)
{
    uint i = get_global_id(0);
    if (i >= num_rays)
        return;
    GEOMETRY_SCENE_FILL(s, i);
    Hit h = intersect_closest(&s, load_ray(rays, i));
    t_out[i] = h.tri == NO_HIT ? INFINITY : h.t;
    tri_out[i] = h.tri;
}

/* Any hit: occluded_out[i] is 1 when something lies on ray i between tmin and tmax. */
kernel void trace_occluded(GEOMETRY_SCENE_PARAMS, global const RayRecord *rays, uint num_rays,
                           global uchar *occluded_out)
{
    uint i = get_global_id(0);
    if (i >= num_rays)
        return;
    GEOMETRY_SCENE_FILL(s, i);
    occluded_out[i] = occluded(&s, load_ray(rays, i)) ? 1 : 0;
}
