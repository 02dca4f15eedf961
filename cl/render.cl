/* Entry point: one pass of num_samples samples for each pixel in a list. Work-item i renders
 * pixel pixels[i] (a region's pixels, or all of them) and writes each sample's radiance, so
 * the host can merge samples in float64 in sample order, whatever the pass size. */

kernel void render_pass(global const TrianglePacket *tri_packets, global const int *tri_material,
                        global const int *tri_light, global const WideBVHNode *nodes,
                        global const Material *materials, global const Light *lights,
                        global const AliasEntry *alias, global const LightTreeNode *tree,
                        global const ulong *tree_trails, global float *cdf_scratch,
                        global const TrianglePacket *emitter_packets,
                        global const WideBVHNode *emitter_nodes, global const int *emitter_light,
                        int num_triangles, int num_lights, int num_emitter_triangles,
                        global const Camera *camera,
                        global const uint *pixels, uint item0, uint num_items,
                        uint num_pixels, uint seed, uint sample0,
                        uint num_samples, global float *out, global uint *counters_out)
{
    uint gid = get_global_id(0);
    if (gid >= num_items)
        return;
    uint i = item0 + gid;   /* launches may cover a pass's pixels in chunks */
    Scene s;
    s.tri_packets = tri_packets;
    s.tri_material = tri_material;
    s.tri_light = tri_light;
    s.nodes = nodes;
    s.materials = materials;
    s.lights = lights;
    s.alias = alias;
    s.tree = tree;
    s.tree_trails = tree_trails;
    /* Only contribution-cdf uses it: N floats per work-item. */
    s.cdf = cdf_scratch + (size_t)gid * (size_t)(CDF_SCRATCH ? num_lights : 0);
    s.emitter_packets = emitter_packets;
    s.emitter_nodes = emitter_nodes;
    s.emitter_light = emitter_light;
    s.num_emitter_triangles = num_emitter_triangles;
    s.num_triangles = num_triangles;
    s.num_lights = num_lights;
    uint pixel = pixels[i];
    uint px = pixel % (uint)camera->width;
    uint py = pixel / (uint)camera->width;
    Counters counters = {0u, 0u, 0u};
    for (uint k = 0u; k < num_samples; ++k) {
        Rng rng = rng_init(seed, RNG_STREAM_RENDER, pixel, sample0 + k);
        float2 jitter = rng_next2(&rng);
        Ray ray = camera_ray(camera, (float)px + jitter.x, (float)py + jitter.y);
        float3 L = radiance(&s, ray, &rng, &counters);
        vstore3(L, (size_t)k * num_pixels + i, out);
    }
    counters_out[COUNTERS_PER_ITEM * i] = counters.shadow_rays;
    counters_out[COUNTERS_PER_ITEM * i + 1] = counters.dropped_zero_distance;
    counters_out[COUNTERS_PER_ITEM * i + 2] = counters.dropped_infinite_pdf;
}
