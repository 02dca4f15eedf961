/* tree: a light sampler that descends the light BVH built on the host (manylights/lighttree.py;
 * Conty Estevez & Kulla 2018, with pbrt-v4's LightBounds::Importance). At each interior node
 * the two children's importances at the shading point, bounds on what their lights can
 * contribute, give the probabilities of going to either; the pmf of a light is the product
 * along its path, which light_sampler_pmf retraces from the light's trail (one bit per level,
 * s->tree_trails) with the same arithmetic, so sample and pmf agree bit for bit. O(depth).
 *
 * NO_LIGHT (pmf 0) is returned when the root's importance is 0: no light can contribute.
 * Below the root the bounds are not monotone (a child's bounding sphere is not inside its
 * parent's), so a node of positive importance can have two children of importance 0: no
 * light below it can contribute. pbrt-v4 gives up there (no light, and a pmf that sums to
 * less than 1); here the descent goes on by the children's powers instead, so it always ends
 * at a light and the pmf sums to 1 over the lights whenever the root's importance is positive.
 * The lights that can contribute get exactly the same probabilities either way; the rest of
 * the mass lands on lights that cannot (their estimate is 0 before any shadow ray is sent).
 *
 * The one 48-bit uniform of the descent (rng.cl's FixedUniform) is spent choice by choice.
 * Each choice is made on the child of the smaller probability q (so the other's, 1 - q,
 * carries no cancellation), and q is first quantised to the grid fixed_choose realises,
 * k / 2^31 with k >= 1 when that child's weight is positive: the probability reported is
 * then the one realised (to 1/r, r the bits left), and a child that can contribute is never
 * made impossible by rounding. */

#define TREE_MAX_DEPTH 64

/* cos(theta_e) of every node: the lights here (one-sided diffuse area lights, point lights)
 * all emit over pi/2 beyond each direction of their normal cone (lighttree.THETA_E). */
#define TREE_COS_THETA_E 0.0f

/* The importance arithmetic is compiled without contraction into fused multiply-adds
 * (FP_CONTRACT OFF in each function below), so that it rounds the same wherever it is
 * inlined: sample and pmf must compute the very same probabilities. */

/* Angular slack (about radians: it is added to the sine of the bounding sphere's half-angle).
 * The bounds must never cull a node whose lights can contribute, and the float32 arithmetic
 * of the angles (normals and cones stored in float32, products of sines and cosines, the
 * sign tests at exactly pi/2) errs by ~1e-6 rad; 1e-4 covers that with a wide margin, at the
 * price of keeping a negligible sliver exact bounds would cull. (pbrt relies on cos(pi/2) in
 * float being -4e-8 instead, which covers only the exactly-grazing case.) The errors that
 * grow with the coordinates' magnitude are the host's: each node's sphere (centre rounded to
 * float32, radius rounded up from float64 and widened by a few ulps of the node's largest
 * coordinate, lighttree.bounding_spheres) contains its box exactly, so on the device only
 * p - centre rounds, relatively to the distance. */
#ifndef TREE_SIN_SLACK
#define TREE_SIN_SLACK 1.0e-4f
#endif

typedef struct {
    float q;     /* probability of the child `small`, quantised: exactly what fixed_choose uses */
    int small;   /* 0: the first child, 1: the second */
} TreeSplit;

/* Two nodes' bounds, one per lane: the two children of a node are evaluated together in
 * float2 arithmetic (half the instructions of two scalar evaluations on a CPU's SIMD). */
typedef struct {
    float2 cx, cy, cz, r;        /* bounding sphere */
    float2 wx, wy, wz;           /* normal cone axis */
    float2 cos_o, sin_o;         /* normal cone half-angle */
    float2 phi;                  /* power */
} TreeBounds2;

/* Nodes a (lane x) and b (lane y). */
inline TreeBounds2 tree_bounds2(global const LightTreeNode *a, global const LightTreeNode *b)
{
    TreeBounds2 t;
    t.cx = (float2)(a->centre[0], b->centre[0]);
    t.cy = (float2)(a->centre[1], b->centre[1]);
    t.cz = (float2)(a->centre[2], b->centre[2]);
    t.r = (float2)(a->radius, b->radius);
    t.wx = (float2)(a->w[0], b->w[0]);
    t.wy = (float2)(a->w[1], b->w[1]);
    t.wz = (float2)(a->w[2], b->w[2]);
    t.cos_o = (float2)(a->cos_theta_o, b->cos_theta_o);
    t.sin_o = (float2)(a->sin_theta_o, b->sin_theta_o);
    t.phi = (float2)(a->phi, b->phi);
    return t;
}

/* cos(max(0, a - b)) and sin(max(0, a - b)) of angles a, b in [0, pi] given by sine and cosine. */
inline float2 tree_cos_sub_clamped(float2 sin_a, float2 cos_a, float2 sin_b, float2 cos_b)
{
    #pragma OPENCL FP_CONTRACT OFF
    return select(cos_a * cos_b + sin_a * sin_b, (float2)(1.0f), cos_a > cos_b);
}

inline float2 tree_sin_sub_clamped(float2 sin_a, float2 cos_a, float2 sin_b, float2 cos_b)
{
    #pragma OPENCL FP_CONTRACT OFF
    return select(sin_a * cos_b - cos_a * sin_b, (float2)(0.0f), cos_a > cos_b);
}

/* pbrt-v4's LightBounds::Importance of two nodes at the shading point (p, n), for one-sided
 * Lambertian receivers: phi cos(theta') / d^2 times cos(max(0, theta_i - theta_b)), where
 * - d^2 is the squared distance to the sphere's centre, clamped below by its radius (as pbrt
 *   clamps by half the box diagonal);
 * - theta_b is the half-angle of the cone of directions from p to the bounding sphere
 *   (pi, no angular bound, when p is inside it);
 * - theta' = max(0, theta_w - theta_o - theta_b), theta_w the angle between the node's normal
 *   axis w and the direction from the centre to p: 0 importance when cos(theta') is at most
 *   cos(theta_e), p being outside every light's emission;
 * - theta_i the angle between n and the direction from p to the centre: the *signed* cosine
 *   (not pbrt's |cos|, our receivers reflect on their normal's side only), so a node whose
 *   whole bounding sphere is below p's horizon has importance 0.
 * Sines of the angles between vectors come from cross products, not sqrt(1 - cos^2), which
 * would err by ~3e-4 rad near 0 and pi. Each result is positive (at least FLT_MIN, at most
 * FLT_MAX) wherever it is not culled. */
inline float2 tree_importance2(const TreeBounds2 *b, float3 p, float3 n)
{
    #pragma OPENCL FP_CONTRACT OFF
    float2 vx = p.x - b->cx, vy = p.y - b->cy, vz = p.z - b->cz;  /* from the centre to p */
    float2 d2 = vx * vx + vy * vy + vz * vz;
    float2 d2c = fmax(fmax(d2, b->r), FLT_MIN);
    float2 d = sqrt(d2);
    float2 inv_d = select((float2)(0.0f), 1.0f / d, d > 0.0f);
    int2 outside = b->r < d;
    float2 sin_b = select((float2)(0.0f), fmin(b->r * inv_d + TREE_SIN_SLACK, 1.0f), outside);
    float2 cos_b = select((float2)(-1.0f), sqrt(fmax((1.0f - sin_b) * (1.0f + sin_b), 0.0f)),
                          outside);       /* inside the sphere: every direction */

    /* Emitter side: theta' = max(0, theta_w - theta_o - theta_b). */
    float2 cos_w = (b->wx * vx + b->wy * vy + b->wz * vz) * inv_d;
    float2 ux = b->wy * vz - b->wz * vy, uy = b->wz * vx - b->wx * vz, uz = b->wx * vy - b->wy * vx;
    float2 sin_w = sqrt(ux * ux + uy * uy + uz * uz) * inv_d;
    float2 cos_x = tree_cos_sub_clamped(sin_w, cos_w, b->sin_o, b->cos_o);
    float2 sin_x = tree_sin_sub_clamped(sin_w, cos_w, b->sin_o, b->cos_o);
    float2 cos_p = tree_cos_sub_clamped(sin_x, cos_x, sin_b, cos_b);

    /* Receiver side: cos(max(0, theta_i - theta_b)), signed. */
    float2 cos_i = -(n.x * vx + n.y * vy + n.z * vz) * inv_d;
    float2 tx = n.y * vz - n.z * vy, ty = n.z * vx - n.x * vz, tz = n.x * vy - n.y * vx;
    float2 sin_i = sqrt(tx * tx + ty * ty + tz * tz) * inv_d;
    float2 cos_ip = tree_cos_sub_clamped(sin_i, cos_i, sin_b, cos_b);

    float2 importance = fmin(fmax(b->phi * cos_p / d2c * cos_ip, FLT_MIN), FLT_MAX);
    return select((float2)(0.0f), importance, (cos_p > TREE_COS_THETA_E) & (cos_ip > 0.0f));
}

/* The importance of one node (both lanes the same node). */
inline float light_bounds_importance(global const LightTreeNode *node, float3 p, float3 n)
{
    TreeBounds2 b = tree_bounds2(node, node);
    return tree_importance2(&b, p, n).x;
}

/* The choice between the children first and first + 1 at the shading point: by their
 * importances, or by their powers where both importances are 0. */
inline TreeSplit tree_split(global const LightTreeNode *tree, const ShadingPoint *sp, int first)
{
    #pragma OPENCL FP_CONTRACT OFF
    TreeBounds2 b = tree_bounds2(&tree[first], &tree[first + 1]);
    float2 imp = tree_importance2(&b, sp->p, sp->n);
    float ia = imp.x, ib = imp.y;
    if (!(ia > 0.0f || ib > 0.0f)) {
        ia = b.phi.x;                         /* > 0 for every node of the tree */
        ib = b.phi.y;
    }
    TreeSplit t;
    t.small = ia <= ib ? 0 : 1;
    float lo = fmin(ia, ib), hi = fmax(ia, ib);
    float ratio = hi > 0.0f ? lo / hi : 0.0f; /* in [0, 1], no overflow */
    float p = ratio / (1.0f + ratio);         /* in [0, 1/2] */
    uint k = (uint)(p * 0x1.0p31f);
    if (lo > 0.0f && k == 0u)
        k = 1u;
    t.q = (float)k * 0x1.0p-31f;              /* fixed_choose turns this back into k exactly */
    return t;
}

/* Can any light contribute at all: a tree with a light of positive power, and the root's
 * importance positive. */
inline bool tree_root_usable(const Scene *s, const ShadingPoint *sp)
{
    global const LightTreeNode *root = &s->tree[0];
    if (s->num_lights <= 0 || (root->is_leaf && root->child < 0))
        return false;
    return light_bounds_importance(root, sp->p, sp->n) > 0.0f;
}

LightChoice light_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u)
{
    LightChoice c;
    c.light = NO_LIGHT;
    c.pmf = 0.0f;
    if (!tree_root_usable(s, sp))
        return c;
    global const LightTreeNode *tree = s->tree;
    FixedUniform f = fixed_uniform(u);
    float pmf = 1.0f;
    int node = 0;
    for (int depth = 0; depth < TREE_MAX_DEPTH && !tree[node].is_leaf; ++depth) {
        int first = tree[node].child;
        TreeSplit t = tree_split(tree, sp, first);
        bool to_small = fixed_choose(&f, t.q);
        pmf *= to_small ? t.q : 1.0f - t.q;
        node = first + (to_small ? t.small : 1 - t.small);
    }
    if (!tree[node].is_leaf)                  /* cannot happen: the depth is at most 63 */
        return c;
    c.light = tree[node].child;
    c.pmf = pmf;
    return c;
}

float light_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light)
{
    if (light < 0 || light >= s->num_lights)
        return 0.0f;
    ulong trail = s->tree_trails[light];
    if (trail >> 63)                          /* not in the tree: zero power */
        return 0.0f;
    if (!tree_root_usable(s, sp))
        return 0.0f;
    global const LightTreeNode *tree = s->tree;
    float pmf = 1.0f;
    int node = 0;
    for (int depth = 0; depth < TREE_MAX_DEPTH && !tree[node].is_leaf; ++depth) {
        int first = tree[node].child;
        TreeSplit t = tree_split(tree, sp, first);
        int bit = (int)((trail >> depth) & 1ul);
        pmf *= bit == t.small ? t.q : 1.0f - t.q;
        node = first + bit;
    }
    return (tree[node].is_leaf && tree[node].child == light) ? pmf : 0.0f;
}
