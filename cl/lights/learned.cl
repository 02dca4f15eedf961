/* learned: the light tree's descent with each node's importance, down to the tree's cut,
 * multiplied by a factor its shading point's cell has learned from what the cell's
 * next-event samples below that node brought, per unit of the tree's own probability of
 * choosing there (the square root of its second moment: manylights/lights/learned.py says
 * how the factors are made and why the estimator stays unbiased). Sample and pmf walk the
 * same weights. While the render learns (learned_records is NULL once it has stopped), every
 * sample's outcome is recorded for its cell and its light's group. Needs lights/tree_descent.cl
 * before it; lights/select_one.cl sends the shadow ray. */

/* The cell of (p, n) at the finest of LEARNED_LEVELS grids, each twice as fine as the one
 * before: the coarsest cell's coordinates and the normal's dominant signed axis, hashed,
 * above three bits (x, y, z) per finer level saying which half of its parent the point is
 * in. So cell >> 3 is the parent's cell, and the host pools a cell's samples with its
 * parents' (manylights/lights/learned.py). */
inline uint learned_cell(const Scene *s, float3 p, float3 n)
{
    float4 g = vload4(0, s->learned_grid);
    float3 q = (p - g.xyz) * g.w;
    uint ix = (uint)(int)floor(q.x), iy = (uint)(int)floor(q.y), iz = (uint)(int)floor(q.z);
    float3 a = fabs(n);
    uint face = a.x >= a.y && a.x >= a.z ? (n.x < 0.0f ? 1u : 0u)
              : (a.y >= a.z ? (n.y < 0.0f ? 3u : 2u) : (n.z < 0.0f ? 5u : 4u));
    const uint fine = LEARNED_LEVELS - 1;
    uint cx = ix >> fine, cy = iy >> fine, cz = iz >> fine;
    uint h = cx * 0x8da6b343u ^ cy * 0xd8163841u ^ cz * 0xcb1ab31fu ^ face * 0x9e3779b9u;
    h ^= h >> 16;                      /* murmur3's finaliser */
    h *= 0x85ebca6bu;
    h ^= h >> 13;
    h *= 0xc2b2ae35u;
    h ^= h >> 16;
    for (int l = (int)fine - 1; l >= 0; --l)
        h = h << 3 | ((ix >> l) & 1u) << 2 | ((iy >> l) & 1u) << 1 | ((iz >> l) & 1u);
    return h & (uint)(LEARNED_CELLS - 1);
}

/* A cell's factors: its row of the table (row 0, every factor 1, for a cell without one). */
inline global const uchar *learned_factors(const Scene *s, uint cell)
{
    return s->learned_table + (size_t)s->learned_rows[cell] * (size_t)LEARNED_NODES;
}

inline int learned_num_factored(const Scene *s)
{
    return (int)s->learned_grid[4];
}

LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    return tree_sampler_sample(s, sp, u, learned_factors(s, learned_cell(s, sp->p, sp->n)),
                               learned_num_factored(s), 0);
}

/* The same choice and, while the render learns, the tree's own pmf of it (for the
 * outcome's record: the descent computes it alongside). */
LightChoice light_sampler_sample_learning(const Scene *s, const ShadingPoint *sp, float2 u,
                                          float *reference_pmf)
{
    return tree_sampler_sample(s, sp, u, learned_factors(s, learned_cell(s, sp->p, sp->n)),
                               learned_num_factored(s), s->learned_records ? reference_pmf : 0);
}

float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    return tree_sampler_pmf(s, sp, light, learned_factors(s, learned_cell(s, sp->p, sp->n)),
                    learned_num_factored(s));
}

/* One next-event sample's outcome (select_one.cl), recorded while the render learns: the
 * work-item's next slot of its learned_records gets (cell, group) and whether the light
 * arrived, the same slot of learned_values the sample's estimate and pmf ratio, and its
 * counter learned_outcomes says how many it has had. No shared counts, no atomics: the host
 * adds the records up (manylights/lights/learner.py), in an order that depends only on the
 * samples. Past its learned_capacity slots a work-item only counts; the host renders it
 * again with room for all (learner.py). */
void light_sampler_outcome(const Scene *s, const ShadingPoint *sp, int light, float pmf,
                           float reference_pmf, float3 v, Counters *counters)
{
    if (!s->learned_records)
        return;
    int group = s->learned_light_group[light];
    if (group < 0)
        return;
    uint k = counters->learned_outcomes++;
    if (k >= s->learned_capacity)
        return;
    uint code = learned_cell(s, sp->p, sp->n) * (uint)LEARNED_GROUPS + (uint)group;
    uint arrived = v.x > 0.0f || v.y > 0.0f || v.z > 0.0f ? 1u : 0u;
    s->learned_records[k] = code << 1 | arrived;
    /* What the tables weigh a node by (manylights/lights/learned.py): the sample's estimate,
     * and the tree's own pmf of its light over the pmf it was chosen with, by which the
     * host recovers the tree's share of each node from samples the tables chose. */
    float y = 0.2126f * v.x + 0.7152f * v.y + 0.0722f * v.z;
    s->learned_values[2 * (size_t)k] = y;
    s->learned_values[2 * (size_t)k + 1] = reference_pmf / pmf;
}
