/* The kernels' own structs, those no buffer stores. The stored ones (Light, Material, Camera,
 * WideBVHNode, TrianglePacket, AliasEntry, LightTreeNode), Counters, the Scene and the
 * constants (NO_LIGHT, NO_HIT, LIGHT_*, ...) are in the header generated from the host's
 * declarations (manylights.renderer.header), before every program: stored vectors there are
 * float[3] (never float3, whose size is 16 bytes), loaded with vload3. */


typedef struct {
    int light;
    float pmf;
} LightChoice;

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

typedef struct {
    float t;
    int tri;         /* NO_HIT when nothing was hit */
    float b1, b2;    /* barycentrics of v1 and v2 */
} Hit;
