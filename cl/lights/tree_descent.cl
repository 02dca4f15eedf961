/* The light tree's descent (lights/tree.cl samples by it, lights/learned.cl resumes it below a
 * node): the light BVH built on the host (manylights/lights/tree.py;
 * Conty Estevez & Kulla 2018, with pbrt-v4's LightBounds::Importance). At each interior node
 * the two children's weights at the shading point, bounds on what their lights can
 * contribute, give the probabilities of going to either; the pmf of a light is the product
 * along its path, which light_sampler_pmf retraces from the light's trail (one bit per level,
 * s->tree_trails) with the same arithmetic, so sample and pmf agree bit for bit. O(depth).
 *
 * Two levels per step: from a node X, the importances of its four grandchildren (a leaf
 * child stands for itself) are computed together in float4, one SIMD evaluation. The choice
 * between X's children A and B weighs each by the sum of its children's importances (or its
 * own, for a leaf), a bound on what its lights contribute as valid as A's own importance and
 * tighter; the choice within the child taken weighs its children by their importances. So a
 * choice at even depth uses the sums, one at odd depth the importances (test_lighttree's
 * dead_ends mirrors this). Half the dependent steps of a level-by-level descent, for the
 * same number of importance evaluations.
 *
 * NO_LIGHT (pmf 0) is returned when the root's importance is 0: no light can contribute.
 * Below the root the bounds are not monotone (a child's bounding sphere is not inside its
 * parent's), so a choice below a node of positive weight can find both weights 0: no light
 * below it can contribute. pbrt-v4 gives up there (no light, and a pmf that sums to less
 * than 1); here the descent goes on by the children's powers instead, so it always ends at a
 * light and the pmf sums to 1 over the lights whenever the root's importance is positive.
 * The lights that can contribute get exactly the same probabilities either way; the rest of
 * the mass lands on lights that cannot (their estimate is 0 before any shadow ray is sent).
 *
 * The one 48-bit uniform of the descent (rng.cl's FixedUniform) is spent choice by choice.
 * Each choice is made on the child of the smaller probability q (so the other's, 1 - q,
 * carries no cancellation), and q is first quantised to the grid fixed_choose realises,
 * k / 2^31 with k >= 1 when that child's weight is positive: the probability reported is
 * then the one realised (to 1/r, r the bits left), and a child that can contribute is never
 * made impossible by rounding. */

/* TREE_MAX_DEPTH, TREE_COS_THETA_E, TREE_SIN_SLACK, TREE_PLANE_SLACK and TREE_IMPORTANCE_MAX
 * come from manylights.constants (the generated header), shared with the host's reference
 * (manylights.lights.tree_reference.node_importance).
 *
 * The importance arithmetic is compiled without contraction into fused multiply-adds
 * (FP_CONTRACT OFF in each function below), so that it rounds the same wherever it is
 * inlined: sample and pmf must compute the very same probabilities.
 *
 * TREE_SIN_SLACK, an angular slack (about radians: it is added to the sine of the bounding
 * sphere's half-angle): the bounds must never cull a node whose lights can contribute, and
 * the float32 arithmetic of the angles (normals and cones stored in float32, products of
 * sines and cosines, the sign tests at exactly pi/2) errs by ~1e-6 rad; 1e-4 covers that with
 * a wide margin, at the price of keeping a negligible sliver exact bounds would cull. (pbrt
 * relies on cos(pi/2) in float being -4e-8 instead, which covers only the exactly-grazing
 * case.) The errors that grow with the coordinates' magnitude are covered where they arise:
 * the host checks that each node's decoded box contains its lights (manylights.lights.
 * tree_nodes), the sphere around it is widened by 4 ulps of its largest coordinate
 * (tree_bounds4), and the box tests' slack is relative to the coordinates' magnitude. */

typedef struct {
    float q;     /* probability of the child `small`, quantised: exactly what fixed_choose uses */
    int small;   /* 0: the first child, 1: the second */
} TreeSplit;

/* The tree's frame (tree_frame): the quantised boxes' origin and step, and the largest
 * coordinate magnitude of the lights' box, for the plane tests' slack. */
typedef struct {
    float3 origin, step;
    float magnitude;
} TreeFrame;

inline TreeFrame tree_frame(const Scene *s)
{
    TreeFrame f;
    float4 a = vload4(0, s->tree_frame), b = vload4(1, s->tree_frame);
    f.origin = a.xyz;
    f.step = b.xyz;
    f.magnitude = b.w;
    return f;
}

inline bool tree_is_leaf(global const LightTreeNode *node) { return node->child <= 0; }

/* A leaf's light (NO_LIGHT for the dummy leaf of a tree without lights). */
inline int tree_leaf_light(global const LightTreeNode *node) { return -node->child - 1; }

/* Up to four nodes' bounds, one per lane (float4 arithmetic: one SIMD evaluation). */
typedef struct {
    float4 lx, ly, lz, hx, hy, hz;   /* box */
    float4 cx, cy, cz, r;            /* its bounding sphere */
    float4 wx, wy, wz;               /* normal cone axis (|w| <= 1, within 2e-5 of unit) */
    float4 cos_o, sin_o;             /* normal cone half-angle */
    float4 phi;                      /* power */
} TreeBounds4;

inline float tree_phi(ushort bits) { return as_float((uint)bits << 16); }

/* The box's corners decoded exactly as the host's quantisation checked them (no fused
 * multiply-add: the host verified containment of these roundings), and the sphere around
 * it widened by 4 float32 ulps of the lights' largest coordinate, so that it contains the
 * box and the points the device computes on its lights. */
inline TreeBounds4 tree_bounds4(global const LightTreeNode *tree, const TreeFrame *f, int4 i)
{
    #pragma OPENCL FP_CONTRACT OFF
    global const LightTreeNode *a = &tree[i.x], *b = &tree[i.y], *c = &tree[i.z], *d = &tree[i.w];
    TreeBounds4 t;
    t.lx = f->origin.x + convert_float4((ushort4)(a->lo[0], b->lo[0], c->lo[0], d->lo[0])) * f->step.x;
    t.ly = f->origin.y + convert_float4((ushort4)(a->lo[1], b->lo[1], c->lo[1], d->lo[1])) * f->step.y;
    t.lz = f->origin.z + convert_float4((ushort4)(a->lo[2], b->lo[2], c->lo[2], d->lo[2])) * f->step.z;
    t.hx = f->origin.x + convert_float4((ushort4)(a->hi[0], b->hi[0], c->hi[0], d->hi[0])) * f->step.x;
    t.hy = f->origin.y + convert_float4((ushort4)(a->hi[1], b->hi[1], c->hi[1], d->hi[1])) * f->step.y;
    t.hz = f->origin.z + convert_float4((ushort4)(a->hi[2], b->hi[2], c->hi[2], d->hi[2])) * f->step.z;
    t.cx = 0.5f * (t.lx + t.hx);
    t.cy = 0.5f * (t.ly + t.hy);
    t.cz = 0.5f * (t.lz + t.hz);
    float4 ex = 0.5f * (t.hx - t.lx), ey = 0.5f * (t.hy - t.ly), ez = 0.5f * (t.hz - t.lz);
    float4 e2 = ex * ex + ey * ey + ez * ez;
    t.r = (float4)(__builtin_sqrtf(e2.x), __builtin_sqrtf(e2.y), __builtin_sqrtf(e2.z),
                   __builtin_sqrtf(e2.w)) * (1.0f + 0x1.0p-20f) + f->magnitude * 0x1.0p-21f;
    const float k = 1.0f / 32767.0f;
    t.wx = convert_float4((short4)(a->w[0], b->w[0], c->w[0], d->w[0])) * k;
    t.wy = convert_float4((short4)(a->w[1], b->w[1], c->w[1], d->w[1])) * k;
    t.wz = convert_float4((short4)(a->w[2], b->w[2], c->w[2], d->w[2])) * k;
    t.cos_o = (float4)(a->cos_theta_o, b->cos_theta_o, c->cos_theta_o, d->cos_theta_o);
    t.sin_o = (float4)(a->sin_theta_o, b->sin_theta_o, c->sin_theta_o, d->sin_theta_o);
    t.phi = (float4)(tree_phi(a->phi), tree_phi(b->phi), tree_phi(c->phi), tree_phi(d->phi));
    return t;
}

/* Lane-wise IEEE square root, inline (inline_builtins.cl's sqrt is scalar; PoCL's vector
 * builtin is a library call). */
inline float4 tree_sqrt4(float4 x)
{
    return (float4)(__builtin_sqrtf(x.x), __builtin_sqrtf(x.y), __builtin_sqrtf(x.z),
                    __builtin_sqrtf(x.w));
}

/* cos(max(0, a - b)) and sin(max(0, a - b)) of angles a, b in [0, pi] given by sine and cosine. */
inline float4 tree_cos_sub_clamped(float4 sin_a, float4 cos_a, float4 sin_b, float4 cos_b)
{
    #pragma OPENCL FP_CONTRACT OFF
    return select(cos_a * cos_b + sin_a * sin_b, (float4)(1.0f), cos_a > cos_b);
}

inline float4 tree_sin_sub_clamped(float4 sin_a, float4 cos_a, float4 sin_b, float4 cos_b)
{
    #pragma OPENCL FP_CONTRACT OFF
    return select(sin_a * cos_b - cos_a * sin_b, (float4)(0.0f), cos_a > cos_b);
}

/* pbrt-v4's LightBounds::Importance of four nodes at the shading point (p, n), for one-sided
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
 * Two exact tests on the box cull what the sphere cannot (a sphere around lights just behind
 * a wall's plane reaches in front of it; from a point inside a sphere every direction is
 * admitted): importance 0 where the whole box is on or behind p's tangent plane
 * (max over the box of n.(x - p) <= 0), and where p is behind every light's emitting side
 * (max over the box of w.(p - x), plus a bound on the distance to the box's farthest point
 * times sin theta_o, <= 0: for every normal m within theta_o of w and every x in the box,
 * m.(p - x) <= 0; exact for one one-sided light). Each test culls only below -TREE_PLANE_SLACK times the
 * coordinates' magnitude, far beyond float32 error.
 * Sines of the angles between vectors come from cross products, not sqrt(1 - cos^2), which
 * would err by ~3e-4 rad near 0 and pi. Each result is positive (at least FLT_MIN, at most
 * TREE_IMPORTANCE_MAX) wherever it is not culled. */
inline float4 tree_importance4(const TreeBounds4 *b, float3 p, float3 n, float magnitude)
{
    #pragma OPENCL FP_CONTRACT OFF
    float4 vx = p.x - b->cx, vy = p.y - b->cy, vz = p.z - b->cz;  /* from the centre to p */
    float4 d2 = vx * vx + vy * vy + vz * vz;
    float4 d2c = fmax(fmax(d2, b->r), FLT_MIN);
    float4 d = tree_sqrt4(d2);
    float4 inv_d = select((float4)(0.0f), 1.0f / d, d > 0.0f);
    int4 outside = b->r < d;
    float4 sin_b = select((float4)(0.0f), fmin(b->r * inv_d + TREE_SIN_SLACK, 1.0f), outside);
    float4 cos_b = select((float4)(-1.0f), tree_sqrt4(fmax((1.0f - sin_b) * (1.0f + sin_b), 0.0f)),
                          outside);       /* inside the sphere: every direction */

    /* Emitter side: theta' = max(0, theta_w - theta_o - theta_b). */
    float4 cos_w = (b->wx * vx + b->wy * vy + b->wz * vz) * inv_d;
    float4 ux = b->wy * vz - b->wz * vy, uy = b->wz * vx - b->wx * vz, uz = b->wx * vy - b->wy * vx;
    float4 sin_w = tree_sqrt4(ux * ux + uy * uy + uz * uz) * inv_d;
    float4 cos_x = tree_cos_sub_clamped(sin_w, cos_w, b->sin_o, b->cos_o);
    float4 sin_x = tree_sin_sub_clamped(sin_w, cos_w, b->sin_o, b->cos_o);
    float4 cos_p = tree_cos_sub_clamped(sin_x, cos_x, sin_b, cos_b);

    /* Receiver side: cos(max(0, theta_i - theta_b)), signed. */
    float4 cos_i = -(n.x * vx + n.y * vy + n.z * vz) * inv_d;
    float4 tx = n.y * vz - n.z * vy, ty = n.z * vx - n.x * vz, tz = n.x * vy - n.y * vx;
    float4 sin_i = tree_sqrt4(tx * tx + ty * ty + tz * tz) * inv_d;
    float4 cos_ip = tree_cos_sub_clamped(sin_i, cos_i, sin_b, cos_b);

    /* The box tests; the farthest point of the box is at most d + r away. */
    float slack = TREE_PLANE_SLACK * fmax(fmax(fmax(fabs(p.x), fabs(p.y)), fabs(p.z)), magnitude);
    float4 lx = b->lx - p.x, ly = b->ly - p.y, lz = b->lz - p.z;  /* corners less p */
    float4 hx = b->hx - p.x, hy = b->hy - p.y, hz = b->hz - p.z;
    float4 above = fmax(n.x * lx, n.x * hx) + fmax(n.y * ly, n.y * hy) + fmax(n.z * lz, n.z * hz);
    float4 front = fmax(-b->wx * lx, -b->wx * hx) + fmax(-b->wy * ly, -b->wy * hy)
                 + fmax(-b->wz * lz, -b->wz * hz);           /* max over x of w.(p - x) */
    int4 behind = (b->cos_o >= 0.0f) & (front + (d + b->r) * b->sin_o <= -slack);

    float4 importance = fmin(fmax(b->phi * cos_p / d2c * cos_ip, FLT_MIN), TREE_IMPORTANCE_MAX);
    return select((float4)(0.0f), importance,
                  (cos_p > TREE_COS_THETA_E) & (cos_ip > 0.0f) & (above > -slack) & ~behind);
}
/* The importance of one node (every lane the same node). */
inline float light_bounds_importance(global const LightTreeNode *tree, const TreeFrame *f,
                                     int node, float3 p, float3 n)
{
    TreeBounds4 b = tree_bounds4(tree, f, (int4)(node));
    return tree_importance4(&b, p, n, f->magnitude).x;
}

/* The choice between two children of weights wa, wb, or of powers pa, pb where both weights
 * are 0. */
inline TreeSplit tree_split(float wa, float wb, float pa, float pb)
{
    #pragma OPENCL FP_CONTRACT OFF
    if (!(wa > 0.0f || wb > 0.0f)) {
        wa = pa;                              /* > 0 for every node of the tree */
        wb = pb;
    }
    TreeSplit t;
    t.small = wa <= wb ? 0 : 1;
    float lo = fmin(wa, wb), hi = fmax(wa, wb);
    float ratio = hi > 0.0f ? lo / hi : 0.0f; /* in [0, 1], no overflow */
    float p = ratio / (1.0f + ratio);         /* in [0, 1/2] */
    uint k = (uint)(p * 0x1.0p31f);
    if (lo > 0.0f && k == 0u)
        k = 1u;
    t.q = (float)k * 0x1.0p-31f;              /* fixed_choose turns this back into k exactly */
    return t;
}

/* One step of two levels below the interior node `node`: its children A = first and
 * B = first + 1, the four lanes (A's children, or A twice if A is a leaf; B's likewise) and
 * their importances (imp: the weights the descent uses; raw: the tree's own, before any
 * learned factors). */
typedef struct {
    int first;
    int a_leaf, b_leaf;
    float phi_a, phi_b;
    int4 lane;
    float4 imp, raw, phi;
} TreeStep;

inline TreeStep tree_step(global const LightTreeNode *tree, const TreeFrame *f,
                          const ShadingPoint *sp, int node, global const uchar *factors,
                          int num_factored)
{
    TreeStep t;
    t.first = tree[node].child;
    global const LightTreeNode *a = &tree[t.first], *b = &tree[t.first + 1];
    t.a_leaf = tree_is_leaf(a);
    t.b_leaf = tree_is_leaf(b);
    t.phi_a = tree_phi(a->phi);
    t.phi_b = tree_phi(b->phi);
    int a0 = t.a_leaf ? t.first : a->child, b0 = t.b_leaf ? t.first + 1 : b->child;
    t.lane = (int4)(a0, t.a_leaf ? a0 : a0 + 1, b0, t.b_leaf ? b0 : b0 + 1);
    TreeBounds4 bounds = tree_bounds4(tree, f, t.lane);
    t.imp = tree_importance4(&bounds, sp->p, sp->n, f->magnitude);
    t.raw = t.imp;
    t.phi = bounds.phi;
    if (factors) {
        /* The learned estimator's factors on the nodes 0 .. num_factored - 1 (a factor k /
         * LEARNED_FACTOR_ONE, k >= LEARNED_FACTOR_MIN > 0): a weight that was positive stays
         * positive. */
        int4 l = t.lane;
        float4 k = (float4)(l.x < num_factored ? factors[l.x] : LEARNED_FACTOR_ONE,
                            l.y < num_factored ? factors[l.y] : LEARNED_FACTOR_ONE,
                            l.z < num_factored ? factors[l.z] : LEARNED_FACTOR_ONE,
                            l.w < num_factored ? factors[l.w] : LEARNED_FACTOR_ONE);
        float4 w = t.imp * (k * (1.0f / (float)LEARNED_FACTOR_ONE));
        t.imp = select((float4)(0.0f), fmax(w, FLT_MIN), t.imp > 0.0f);
    }
    return t;
}

/* The first choice of a step: A against B, each weighed by its children's importances
 * (imp: the step's imp or raw). */
inline TreeSplit tree_step_split(const TreeStep *t, float4 imp)
{
    float wa = t->a_leaf ? imp.x : imp.x + imp.y;
    float wb = t->b_leaf ? imp.z : imp.z + imp.w;
    return tree_split(wa, wb, t->phi_a, t->phi_b);
}

/* The second choice, within the interior child `side` (0: A, 1: B) taken by the first. */
inline TreeSplit tree_step_split_within(const TreeStep *t, float4 imp, int side)
{
    float2 w = side ? imp.zw : imp.xy;
    float2 p = side ? t->phi.zw : t->phi.xy;
    return tree_split(w.x, w.y, p.x, p.y);
}

/* The probability of taking `side` (0: the first child) at a split. */
inline float tree_taken(TreeSplit t, int side)
{
    return side == t.small ? t.q : 1.0f - t.q;
}

/* Can any light contribute at all: a tree with a light of positive power, and the root's
 * importance positive. */
inline bool tree_root_usable(const Scene *s, const TreeFrame *f, const ShadingPoint *sp)
{
    global const LightTreeNode *root = &s->tree[0];
    if (s->num_lights <= 0 || (tree_is_leaf(root) && tree_leaf_light(root) < 0))
        return false;
    return light_bounds_importance(s->tree, f, 0, sp->p, sp->n) > 0.0f;
}

/* The descent from `node` at (even) `depth` down to a leaf or to depth `stop`; the choices'
 * probabilities multiply *pmf. `factors` (NULL for none): the learned estimator's factors on
 * the importances of nodes 0 .. num_factored - 1; `tree_pmf` (NULL: not wanted) is then
 * multiplied by the probabilities the tree's own weights give the same choices, which
 * tree_retrace without factors computes alike. */
inline int tree_descend(global const LightTreeNode *tree, const TreeFrame *fr,
                        const ShadingPoint *sp, int node,
                        int depth, int stop, FixedUniform *f, float *pmf,
                        global const uchar *factors, int num_factored, float *tree_pmf)
{
    while (depth < stop && !tree_is_leaf(&tree[node])) {
        TreeStep st = tree_step(tree, fr, sp, node, factors, num_factored);
        TreeSplit t = tree_step_split(&st, st.imp);
        bool to_small = fixed_choose(f, t.q);
        *pmf *= to_small ? t.q : 1.0f - t.q;
        int side = to_small ? t.small : 1 - t.small;
        if (tree_pmf)
            *tree_pmf *= tree_taken(tree_step_split(&st, st.raw), side);
        node = st.first + side;
        ++depth;
        if (side ? st.b_leaf : st.a_leaf)
            break;
        t = tree_step_split_within(&st, st.imp, side);
        to_small = fixed_choose(f, t.q);
        *pmf *= to_small ? t.q : 1.0f - t.q;
        int bit = to_small ? t.small : 1 - t.small;
        if (tree_pmf)
            *tree_pmf *= tree_taken(tree_step_split_within(&st, st.raw, side), bit);
        node = (side ? st.lane.z : st.lane.x) + bit;
        ++depth;
    }
    return node;
}

/* The same path retraced from a trail (bit d: the second child at depth d). */
inline int tree_retrace(global const LightTreeNode *tree, const TreeFrame *fr,
                        const ShadingPoint *sp, int node,
                        int depth, int stop, ulong trail, float *pmf,
                        global const uchar *factors, int num_factored)
{
    while (depth < stop && !tree_is_leaf(&tree[node])) {
        TreeStep st = tree_step(tree, fr, sp, node, factors, num_factored);
        TreeSplit t = tree_step_split(&st, st.imp);
        int side = (int)((trail >> depth) & 1ul);
        *pmf *= side == t.small ? t.q : 1.0f - t.q;
        node = st.first + side;
        ++depth;
        if (side ? st.b_leaf : st.a_leaf)
            break;
        t = tree_step_split_within(&st, st.imp, side);
        int bit = (int)((trail >> depth) & 1ul);
        *pmf *= bit == t.small ? t.q : 1.0f - t.q;
        node = (side ? st.lane.z : st.lane.x) + bit;
        ++depth;
    }
    return node;
}

/* The tree's sample and pmf (tree_sampler_sample, tree_sampler_pmf), with the importances of
 * nodes 0 .. num_factored - 1 multiplied by `factors` (NULL: the tree's own weights).
 * `tree_pmf` (NULL: not wanted): set to the pmf of the chosen light by the tree's own
 * weights (tree_descend). */
inline LightChoice tree_sampler_sample(const Scene *s, const ShadingPoint *sp, float2 u,
                                       global const uchar *factors, int num_factored,
                                       float *tree_pmf)
{
    LightChoice c;
    c.light = NO_LIGHT;
    c.pmf = 0.0f;
    TreeFrame fr = tree_frame(s);
    if (!tree_root_usable(s, &fr, sp))
        return c;
    global const LightTreeNode *tree = s->tree;
    FixedUniform f = fixed_uniform(u);
    float pmf = 1.0f;
    if (tree_pmf)
        *tree_pmf = 1.0f;
    int node = tree_descend(tree, &fr, sp, 0, 0, TREE_MAX_DEPTH, &f, &pmf, factors, num_factored,
                            tree_pmf);
    if (!tree_is_leaf(&tree[node]))           /* cannot happen: the depth is at most 63 */
        return c;
    c.light = tree_leaf_light(&tree[node]);
    c.pmf = pmf;
    return c;
}

inline float tree_sampler_pmf(const Scene *s, const ShadingPoint *sp, int light,
                              global const uchar *factors, int num_factored)
{
    if (light < 0 || light >= s->num_lights)
        return 0.0f;
    ulong trail = s->tree_trails[light];
    if (trail >> 63)                          /* not in the tree: zero power */
        return 0.0f;
    TreeFrame fr = tree_frame(s);
    if (!tree_root_usable(s, &fr, sp))
        return 0.0f;
    float pmf = 1.0f;
    int node = tree_retrace(s->tree, &fr, sp, 0, 0, TREE_MAX_DEPTH, trail, &pmf, factors,
                            num_factored);
    global const LightTreeNode *leaf = &s->tree[node];
    return (tree_is_leaf(leaf) && tree_leaf_light(leaf) == light) ? pmf : 0.0f;
}
