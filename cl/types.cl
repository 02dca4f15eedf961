/* The kernels' own structs, those no buffer stores. The stored ones (Light, Material, Camera,
 * WideBVHNode, TrianglePacket, AliasEntry, LightTreeNode) and the constants (NO_LIGHT, NO_HIT,
 * LIGHT_*, ...) are in the header generated from the host's declarations
 * (manylights.renderer.header), before every program: stored vectors there are float[3]
 * (never float3, whose size is 16 bytes), loaded with vload3. */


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
