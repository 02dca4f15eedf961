"""The constants the host and the device share, in one table: each is a Python name here and a
#define, with its comment, in the header generated before every program
(manylights.renderer.header). Neither side writes them a second time."""

from __future__ import annotations

from manylights.renderer.layout import ConstantTable

TABLE = ConstantTable()
_c = TABLE.add

# Lights (manylights.scene.model, struct Light).
LIGHT_PARALLELOGRAM = _c("LIGHT_PARALLELOGRAM", 0,
                         "Light.type: points p + a e1 + b e2, (a, b) in the unit square")
LIGHT_TRIANGLE = _c("LIGHT_TRIANGLE", 1, "Light.type: points p + a e1 + b e2, a + b <= 1")
LIGHT_POINT = _c("LIGHT_POINT", 2, "Light.type: a point light at p")
NO_LIGHT = _c("NO_LIGHT", -1, "'No light': what a light sampler returns with pmf 0, and the "
              "light of a triangle that does not emit")

# Geometry (manylights.accel.wide_bvh, cl/accel).
NO_HIT = _c("NO_HIT", -1, "Hit.tri when nothing was hit")
EMPTY_CHILD = _c("EMPTY_CHILD", -2**31, "WideBVHNode.child[k] of a slot with no child")
WIDE_LEAF_PACKET_BITS = _c("WIDE_LEAF_PACKET_BITS", 3,
                           "A leaf reference -1 - (first_packet << bits | packets - 1): the "
                           "bits of a leaf's packet count")
WIDE_STACK_SIZE = _c("WIDE_STACK_SIZE", 3 * (64 // 2) + 1,
                     "Entries of the wide BVH's traversal stack: the binary tree's depth "
                     "stays below 64 (manylights.accel.bvh.STACK_SIZE), so the wide one has "
                     "at most 32 levels, and 3 entries a level (4 children pushed, 1 popped) "
                     "plus one")

# Light sampling (cl/lights/point_on_light.cl): why a light sample that could carry light has
# pdf 0 (counted by the render as Counters.dropped_*).
DROPPED_NONE = _c("DROPPED_NONE", 0, "LightSample.dropped: not dropped")
DROPPED_ZERO_DISTANCE = _c("DROPPED_ZERO_DISTANCE", 1,
                           "LightSample.dropped: the point is on the light (distance 0)")
DROPPED_INFINITE_PDF = _c("DROPPED_INFINITE_PDF", 2,
                          "LightSample.dropped: the solid-angle density overflows float32")

# The light tree (manylights.lights.tree, cl/lights/tree.cl).
TREE_MAX_DEPTH = _c("TREE_MAX_DEPTH", 64,
                    "Trails are 64-bit: a leaf is at most 63 edges below the root (bit 63 "
                    "marks a light not in the tree)")
TREE_COS_THETA_E = _c("TREE_COS_THETA_E", 0.0,
                      "cos(theta_e) of every node: the lights here (one-sided diffuse area "
                      "lights, point lights) all emit over pi/2 beyond each direction of "
                      "their normal cone")
TREE_SIN_SLACK = _c("TREE_SIN_SLACK", 1.0e-4,
                    "Angular slack added to the sine of a bounding sphere's half-angle, so "
                    "that float32 error (~1e-6 rad) never culls a node that can contribute "
                    "(cl/lights/tree.cl explains)")
TREE_PLANE_SLACK = _c("TREE_PLANE_SLACK", 1.0e-5,
                      "The light tree's box tests (a box behind a point's tangent plane, a "
                      "point behind every light's emitting side) cull only beyond this share "
                      "of the coordinates' magnitude, far beyond float32 error (~5e-7)")
TREE_IMPORTANCE_MAX = _c("TREE_IMPORTANCE_MAX", 2.0**126,
                         "Largest node importance: half FLT_MAX, so that a sum of two (a "
                         "child's weight) stays finite")

# The learned estimator (manylights.lights.learned, cl/lights/learned.cl).
LEARNED_GROUPS = _c("LEARNED_GROUPS", 256,
                    "Most groups of lights (nodes of a cut of the light tree) whose shadow "
                    "rays a cell counts")
LEARNED_NODES = _c("LEARNED_NODES", 512,
                   "Entries of a cell's table: a factor for each node of the tree down to "
                   "the cut (the nodes are in breadth-first order)")
LEARNED_CELLS = _c("LEARNED_CELLS", 1 << 17,
                   "Cells of the hashed grid over shading points, at its finest level (a "
                   "power of two, at least 8^(LEARNED_LEVELS - 1))")
LEARNED_ROWS = _c("LEARNED_ROWS", 1 << 14,
                  "Most cells with factors of their own (a row of the table); the others "
                  "have the tree's own weights")
LEARNED_LEVELS = _c("LEARNED_LEVELS", 3,
                    "Levels of the learned estimator's grid, each twice as fine as the one "
                    "before: a cell's samples are pooled with its parents'")
LEARNED_UNTIL = _c("LEARNED_UNTIL", 8,
                   "Samples per pixel the learned estimator learns from: the tables made at "
                   "this index are kept for the rest of the render, and its later samples "
                   "count nothing")
LEARNED_FACTOR_ONE = _c("LEARNED_FACTOR_ONE", 255,
                        "A table entry k is the factor k / LEARNED_FACTOR_ONE on a node's "
                        "importance (one byte)")
LEARNED_FACTOR_MIN = _c("LEARNED_FACTOR_MIN", 13,
                        "The smallest entry (a factor of about 1/20): a node that can "
                        "contribute keeps at least this share of its importance, whatever was "
                        "learned")

# Every entry is this module's name of the same value.
assert all(globals()[n] == c.value for n, c in TABLE.constants.items())
