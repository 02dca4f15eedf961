/* Entry points: one pass of num_samples samples for each pixel in a list. Work-item i renders
 * pixel pixels[i] (a region's pixels, or all of them).
 * - render_pass writes each sample's radiance, so that the host can merge samples in float64 in
 *   sample order, whatever the pass size (regions, clusters, resumed renders);
 * - render_pass_sums (devices with doubles) adds each sample, in sample order, to the pixel's
 *   float64 sums kept on the device between passes: the very additions the host would make, so
 *   the image is the same bit for bit, without 12 bytes a sample to copy and add on the host.
 * A pass covers samples sample0 .. sample0 + num_samples - 1 of every item; with item_range
 * (uint2 per item, NULL for none) item i's samples are counted from its own first sample
 * item_range[i].x and stop before item_range[i].y, so that one launch serves pixels whose
 * sample counts differ (the later rounds of a refined selective render). */

/* The parameters both kernels share, and the Scene they make of them. */
#define RENDER_PASS_PARAMS                                                                    \
    global const TrianglePacket *tri_packets, global const int *tri_material,                \
    global const int *tri_light, global const WideBVHNode *nodes,                            \
    global const Material *materials, global const Light *lights,                            \
    global const AliasEntry *alias, global const LightTreeNode *tree,                        \
    global const ulong *tree_trails, global float *cdf_scratch,                              \
    global const TrianglePacket *emitter_packets, global const WideBVHNode *emitter_nodes,   \
    global const int *emitter_light, int num_triangles, int num_lights,                      \
    int num_emitter_triangles, global const Camera *camera, global const uint *pixels,       \
    uint item0, uint num_items, uint num_pixels, uint seed, uint sample0, uint num_samples,  \
    global const uint2 *item_range

#define RENDER_PASS_SCENE(s, gid)                                                             \
    Scene s;                                                                                  \
    s.tri_packets = tri_packets;                                                              \
    s.tri_material = tri_material;                                                            \
    s.tri_light = tri_light;                                                                  \
    s.nodes = nodes;                                                                          \
    s.materials = materials;                                                                  \
    s.lights = lights;                                                                        \
    s.alias = alias;                                                                          \
    s.tree = tree;                                                                            \
    s.tree_trails = tree_trails;                                                              \
    /* Only contribution-cdf uses it: N floats per work-item. */                              \
    s.cdf = cdf_scratch + (size_t)(gid) * (size_t)(CDF_SCRATCH ? num_lights : 0);            \
    s.emitter_packets = emitter_packets;                                                      \
    s.emitter_nodes = emitter_nodes;                                                          \
    s.emitter_light = emitter_light;                                                          \
    s.num_emitter_triangles = num_emitter_triangles;                                          \
    s.num_triangles = num_triangles;                                                          \
    s.num_lights = num_lights

/* Sample `sample` of pixel (px, py). */
ALWAYS_INLINE float3 render_sample(const Scene *s, global const Camera *camera, uint seed,
                                   uint pixel, uint sample, Counters *counters)
{
    Rng rng = rng_init(seed, RNG_STREAM_RENDER, pixel, sample);
    float2 jitter = rng_next2(&rng);
    uint px = pixel % (uint)camera->width;
    uint py = pixel / (uint)camera->width;
    Ray ray = camera_ray(camera, (float)px + jitter.x, (float)py + jitter.y);
#ifdef INJECT_NONFINITE_PIXEL   /* tests only: odd samples of one pixel are NaN */
    if (pixel == INJECT_NONFINITE_PIXEL && (sample & 1u))
        return (float3)(NAN, 0.0f, 0.0f);
#endif
    return radiance(s, ray, &rng, counters);
}

/* Item i's samples in this pass: first .. end - 1 (none when end <= first); k counts from
 * first, which places a sample in render_pass's output. */
ALWAYS_INLINE uint2 pass_samples(global const uint2 *item_range, uint i, uint sample0,
                                 uint num_samples)
{
    if (!item_range)
        return (uint2)(sample0, sample0 + num_samples);
    uint2 r = item_range[i];
    uint first = r.x + sample0;
    return (uint2)(first, first < r.y ? min(first + num_samples, r.y) : first);
}

ALWAYS_INLINE void store_counters(global uint *counters_out, uint i, Counters c)
{
    counters_out[COUNTERS_PER_ITEM * i] = c.shadow_rays;
    counters_out[COUNTERS_PER_ITEM * i + 1] = c.dropped_zero_distance;
    counters_out[COUNTERS_PER_ITEM * i + 2] = c.dropped_infinite_pdf;
}

kernel void render_pass(RENDER_PASS_PARAMS, global float *out, global uint *counters_out)
{
    uint gid = get_global_id(0);
    if (gid >= num_items)
        return;
    uint i = item0 + gid;   /* launches may cover a pass's pixels in chunks */
    RENDER_PASS_SCENE(s, gid);
    uint pixel = pixels[i];
    Counters counters = {0u, 0u, 0u};
    uint2 range = pass_samples(item_range, i, sample0, num_samples);
    for (uint k = 0u; k < range.y - range.x; ++k)
        vstore3(render_sample(&s, camera, seed, pixel, range.x + k, &counters),
                (size_t)k * num_pixels + i, out);
    store_counters(counters_out, i, counters);
}

#ifdef cl_khr_fp64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

/* sum and sum_sq: (pixels, 3) doubles, count the samples added to each, indexed by pixel
 * (the list may be in any order) or, with by_item, by the item's place in the list (a
 * region's own accumulators); nonfinite, by item, the samples of this pass left out because
 * a channel is not finite (as manylights.accumulate). */
kernel void render_pass_sums(RENDER_PASS_PARAMS, global double *sum, global double *sum_sq,
                             global ulong *count, global uint *nonfinite,
                             global uint *counters_out, uint by_item)
{
    /* No fused multiply-add: the host's sums square and add in two roundings. */
    #pragma OPENCL FP_CONTRACT OFF
    uint gid = get_global_id(0);
    if (gid >= num_items)
        return;
    uint i = item0 + gid;
    RENDER_PASS_SCENE(s, gid);
    uint pixel = pixels[i];
    Counters counters = {0u, 0u, 0u};
    size_t j = by_item ? i : pixel;
    double s0 = sum[3 * j], s1 = sum[3 * j + 1], s2 = sum[3 * j + 2];
    double q0 = sum_sq[3 * j], q1 = sum_sq[3 * j + 1], q2 = sum_sq[3 * j + 2];
    ulong n = count[j];
    uint bad = 0u;
    uint2 range = pass_samples(item_range, i, sample0, num_samples);
    for (uint k = range.x; k < range.y; ++k) {
        float3 L = render_sample(&s, camera, seed, pixel, k, &counters);
        if (!(isfinite(L.x) && isfinite(L.y) && isfinite(L.z))) {
            ++bad;
            continue;
        }
        double x = (double)L.x, y = (double)L.y, z = (double)L.z;
        s0 = s0 + x;
        s1 = s1 + y;
        s2 = s2 + z;
        double xx = x * x, yy = y * y, zz = z * z;
        q0 = q0 + xx;
        q1 = q1 + yy;
        q2 = q2 + zz;
        ++n;
    }
    sum[3 * j] = s0;
    sum[3 * j + 1] = s1;
    sum[3 * j + 2] = s2;
    sum_sq[3 * j] = q0;
    sum_sq[3 * j + 1] = q1;
    sum_sq[3 * j + 2] = q2;
    count[j] = n;
    nonfinite[i] = bad;
    store_counters(counters_out, i, counters);
}
#endif
