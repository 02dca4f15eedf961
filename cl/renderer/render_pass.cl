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

/* Their parameters (RENDER_PASS_PARAMS, RENDER_PASS_SUMS_PARAMS), the Scene and SCENE_FILL,
 * which makes the Scene of those parameters, come from the generated header
 * (manylights.renderer.scene_params declares them; the host passes arguments by name). */

/* Sample `sample` of pixel (px, py). */
ALWAYS_INLINE float3 render_sample(const Scene *s, uint seed, uint pixel, uint sample,
                                   Counters *counters)
{
    global const Camera *camera = s->camera;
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

kernel void render_pass(RENDER_PASS_PARAMS)
{
    uint gid = get_global_id(0);
    if (gid >= num_items)
        return;
    uint i = item0 + gid;   /* launches may cover a pass's pixels in chunks */
    SCENE_FILL(s, gid);
    uint pixel = pixels[i];
    Counters counters = {0};
    uint2 range = pass_samples(item_range, i, sample0, num_samples);
    for (uint k = 0u; k < range.y - range.x; ++k)
        vstore3(render_sample(&s, seed, pixel, range.x + k, &counters),
                (size_t)k * num_pixels + i, out);
    store_counters(counters_out, i, counters);
}

#ifdef cl_khr_fp64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

/* sum and sum_sq: (pixels, 3) doubles, count the samples added to each, indexed by pixel
 * (the list may be in any order) or, with by_item, by the item's place in the list (a
 * region's own accumulators); nonfinite, by item, the samples of this pass left out because
 * a channel is not finite (as manylights.accumulate). */
kernel void render_pass_sums(RENDER_PASS_SUMS_PARAMS)
{
    /* No fused multiply-add: the host's sums square and add in two roundings. */
    #pragma OPENCL FP_CONTRACT OFF
    uint gid = get_global_id(0);
    if (gid >= num_items)
        return;
    uint i = item0 + gid;
    SCENE_FILL(s, gid);
    uint pixel = pixels[i];
    Counters counters = {0};
    size_t j = by_item ? i : pixel;
    double s0 = sum[3 * j], s1 = sum[3 * j + 1], s2 = sum[3 * j + 2];
    double q0 = sum_sq[3 * j], q1 = sum_sq[3 * j + 1], q2 = sum_sq[3 * j + 2];
    ulong n = count[j];
    uint bad = 0u;
    uint2 range = pass_samples(item_range, i, sample0, num_samples);
    for (uint k = range.x; k < range.y; ++k) {
        float3 L = render_sample(&s, seed, pixel, k, &counters);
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
