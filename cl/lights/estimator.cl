/* The estimator contract. Every estimator file defines
 *   estimate_direct(s, sp, rng, counters): an unbiased estimate of the light arriving
 *       directly at sp and reflected towards sp->wo (one shadow ray, except `all`);
 *   nee_light_pmf(s, sp, light): the probability that estimate_direct picks `light` at sp,
 *       which the BSDF side of MIS needs.
 * A light sampler (ESTIMATOR_SELECTS_ONE, as pbrt-v4's LightSampler) defines instead
 *   light_sampler_sample(s, sp, u) -> (light, pmf), with NO_LIGHT and pmf 0 when no light
 *       can contribute, and
 *   light_sampler_pmf(s, sp, light) for any light, equal to the pmf sample returns;
 * and lights/select_one.cl turns it into estimate_direct. */

float3 estimate_direct(const Scene *s, const ShadingPoint *sp, Rng *rng, Counters *counters);
float nee_light_pmf(const Scene *s, const ShadingPoint *sp, int light);
#ifdef ESTIMATOR_SELECTS_ONE
LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u);
float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light);
#endif
#ifdef LIGHT_SAMPLER_OUTCOMES
/* A sampler that learns chooses by light_sampler_sample_learning, which also gives a
 * reference pmf of the choice it wants back (for learned, the tree's own), and is told each
 * next-event sample's light, the pmf it was chosen with, that reference pmf and its value v
 * (0: blocked or dark), with the work-item's counters (where it keeps how many it has
 * recorded). */
LightChoice light_sampler_sample_learning(const Scene *s, const ShadingPoint *sp, float2 u,
                                          float *reference_pmf);
void light_sampler_outcome(const Scene *s, const ShadingPoint *sp, int light, float pmf,
                           float reference_pmf, float3 v, Counters *counters);
#endif

#ifndef SHADOW_RAYS
#define SHADOW_RAYS 1
#endif
#ifndef MAX_DEPTH
#define MAX_DEPTH 2
#endif
#ifndef RR_DEPTH
#define RR_DEPTH 5
#endif
#ifndef CDF_SCRATCH
#define CDF_SCRATCH 0
#endif
