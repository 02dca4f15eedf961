/* Struct layouts shared by every kernel. Each stored struct is mirrored by a numpy dtype in
 * manylights/renderer/records.py, and tests/test_layouts.py checks both against the device's sizeof
 * and offsetof. Stored vectors are float[3] (never float3, whose size is 16 bytes) and are
 * loaded with vload3. The constants (NO_LIGHT, NO_HIT, LIGHT_*, ...) are #defined by the
 * header generated from manylights.constants, before every program. */


/* The BVH, four children a node (manylights/accel/wide_bvh.py): child k's box is
 * bounds[axis][0 = min, 1 = max][k], so one float4 slab test checks all four. child[k] >= 0 is
 * an interior node, EMPTY_CHILD no child, and any other negative value a leaf of packets,
 * -1 - (first_packet * 8 + packets - 1). */
typedef struct {
    float bounds[3][2][4];
    int child[4];
    int pad[4];
} WideBVHNode;

/* Four triangles, v[vertex][axis][lane], for one float4 Woop test; triangle 4 * packet + lane.
 * Unused lanes hold a triangle of zero area (one vertex three times). */
typedef struct {
    float v[3][3][4];
} TrianglePacket;

typedef struct {
    float p[3];        /* corner of an area light, position of a point light */
    int type;          /* LIGHT_* */
    float e1[3];
    float area;        /* 0 for a point light */
    float e2[3];
    float power;       /* emitted power (luminance), for power-proportional choice */
    float n[3];        /* unit normal, the side an area light emits on */
    int pad0;
    float emission[3]; /* radiance (area) or intensity (point) */
    int pad1;
} Light;

typedef struct {
    float reflectance[3];
    int twosided;
} Material;

typedef struct {
    float origin[3];
    float tan_x;       /* half-extent of the film at unit distance, right */
    float forward[3];
    float tan_y;       /* half-extent of the film at unit distance, up */
    float right[3];
    int width;
    float up[3];
    int height;
} Camera;

/* Walker/Vose alias table for power-proportional choice, built in float64 on the host. */
typedef struct {
    float prob;    /* probability of keeping this cell rather than taking its alias */
    int alias;
    float pmf;     /* the light's own selection probability, for pmf(light) in O(1) */
    int pad;
} AliasEntry;

/* A node of the light BVH (Conty Estevez & Kulla 2018, as pbrt-v4's BVHLightSampler), 48
 * bytes; siblings are adjacent, so the two children the descent evaluates together are one
 * 96-byte read. The bounding sphere (not pbrt's box) is what the importance uses, computed on
 * the host, so the device does not recompute a centre and a radius at every visit. */
typedef struct {
    float centre[3];    /* bounding sphere of the lights below: contains their box */
    float radius;
    float w[3];         /* normal cone axis: every light's normal is within theta_o of w */
    float phi;          /* emitted power (luminance) of the lights below */
    float cos_theta_o;
    float sin_theta_o;
    int child;          /* interior: first child (the second is child + 1); leaf: light index */
    int is_leaf;
} LightTreeNode;

typedef struct {
    int light;
    float pmf;
} LightChoice;

/* The scene as the kernels see it: a private struct of pointers into global buffers. */
typedef struct {
    global const TrianglePacket *tri_packets;
    global const int *tri_material;  /* triangle (packet slot) order */
    global const int *tri_light;     /* slot order; NO_LIGHT where the triangle does not emit */
    global const WideBVHNode *nodes;
    global const Material *materials;
    global const Light *lights;
    global const AliasEntry *alias;         /* power, ris (power source) */
    global const LightTreeNode *tree;       /* tree, ris (tree source) */
    global const ulong *tree_trails;        /* per light: the branches from the root to it */
    global float *cdf;                      /* contribution-cdf: this work-item's N floats */
    /* direct with MIS: a BVH of the emitting triangles alone, and each slot's light. */
    global const TrianglePacket *emitter_packets;
    global const WideBVHNode *emitter_nodes;
    global const int *emitter_light;
    int num_triangles;
    int num_lights;
    int num_emitter_triangles;
} Scene;

typedef struct {
    float3 p;
    float3 n;        /* geometric normal, turned towards wo for two-sided materials */
    float3 wo;       /* towards the viewer */
    float3 albedo;
    int material;
} ShadingPoint;

typedef struct {
    float3 o;
    float3 d;
    float tmin;
    float tmax;
} Ray;

/* What one work-item counts: shadow rays sent, and light samples dropped because their
 * solid-angle density does not exist (distance 0) or overflows float32 (a light seen exactly
 * edge-on, a tiny light): a dropped sample contributes 0 instead of Inf or NaN. */
typedef struct {
    uint shadow_rays;
    uint dropped_zero_distance;
    uint dropped_infinite_pdf;
} Counters;

#define COUNTERS_PER_ITEM 3

typedef struct {
    float t;
    int tri;         /* NO_HIT when nothing was hit */
    float b1, b2;    /* barycentrics of v1 and v2 */
} Hit;
