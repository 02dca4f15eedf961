"""The light structures built on the host for the estimators that read them, each declared
once: its kernel buffers (element type, comment, size for a scene of T triangles and N
lights), its builder and the host memory its build peaks at. Registry rows name them
(Estimator.structures); the kernels' parameters and the device Scene
(manylights.renderer.scene_params), DeviceScene's uploads and the memory estimate
(manylights.renderer.memory) all come from these declarations.

Adding a buffer to a structure is one line in its `buffers` (and its builder returns it);
adding a structure is one declaration here and its name in LIGHT_STRUCTURES.
"""

from __future__ import annotations

import numpy as np

from manylights.accel.bvh import build_bvh
from manylights.constants import LEARNED_CELLS, LEARNED_GROUPS, LEARNED_NODES, LEARNED_ROWS
from manylights.accel.wide_bvh import (TRIANGLE_PACKET, WIDE_BVH_NODE, build_emitter_bvh,
                                       estimated_nodes, estimated_slots)
from manylights.lights.alias import build_alias_table
from manylights.lights import learned
from manylights.lights.learner import RECORD_BUDGET_BYTES
from manylights.lights.tree import last_light_tree
from manylights.renderer.layout import LightStructure, buffer
from manylights.renderer.records import ALIAS_ENTRY, LIGHT_TREE_NODE, light_power


def _build_alias(scene, bvh):
    return {"alias": build_alias_table(light_power(scene.lights))}


ALIAS = LightStructure(
    "alias", "Walker/Vose alias table over the lights' power, built in float64",
    buffers=(buffer("alias", ALIAS_ENTRY, "power, ris (power source): one entry a light",
                    count=lambda t, n: max(n, 1)),),
    build=_build_alias,
    host_peak_bytes=lambda t, n: 120 * n)     # tracemalloc, 10^4 .. 10^5 lights


def _build_tree(scene, bvh):
    tree = last_light_tree(scene.lights)
    return {"tree": tree.nodes, "tree_frame": tree.frame, "tree_trails": tree.trails}


TREE = LightStructure(
    "tree", "The light BVH (manylights.lights.tree) and each light's trail through it",
    buffers=(buffer("tree", LIGHT_TREE_NODE, "tree, ris (tree source): 2N - 1 nodes",
                    count=lambda t, n: max(2 * n - 1, 1)),
             buffer("tree_frame", "float", "origin x, y, z, 0, step x, y, z and the "
                    "coordinates' magnitude of the nodes' quantised boxes", count=lambda t, n: 8),
             buffer("tree_trails", "ulong", "per light: the branches from the root to it",
                    count=lambda t, n: max(n, 1))),
    build=_build_tree,
    host_peak_bytes=lambda t, n: 300 * n)     # benchmarks/light_memory.py: 261 B at 10^6


# The emitter BVH covers the (at most two) triangles of each area light.
EMITTER_TRIANGLES_PER_LIGHT = 2


def _build_emitters(scene, bvh):
    wide, light = build_emitter_bvh(scene.triangles, scene.tri_light,
                                    build_bvh(scene.triangles) if bvh is None else bvh)
    return {"emitter_packets": wide.packets, "emitter_nodes": wide.nodes,
            "emitter_light": light}


def _emitter_slots(n):
    return estimated_slots(EMITTER_TRIANGLES_PER_LIGHT * n)


EMITTERS = LightStructure(
    "emitters", "direct with MIS: a BVH of the emitting triangles alone, and each slot's light",
    buffers=(buffer("emitter_packets", TRIANGLE_PACKET, "the emitting triangles, four a packet",
                    count=lambda t, n: _emitter_slots(n) // 4 + 1),
             buffer("emitter_nodes", WIDE_BVH_NODE, "their BVH",
                    count=lambda t, n: estimated_nodes(EMITTER_TRIANGLES_PER_LIGHT * n)),
             buffer("emitter_light", "int", "each slot's light",
                    count=lambda t, n: _emitter_slots(n))),
    # Its build cuts the scene's BVH (prune_bvh) rather than building one: its host memory
    # is not counted apart from the scene BVH's build, which the estimate counts already.
    build=_build_emitters)

def _build_learned(scene, bvh):
    return learned.layout_buffers(learned.layout_of(scene))


LEARNED = LightStructure(
    "learned", "learned: the light tree's groups and the grid of cells (manylights.lights."
    "learned); the tables and the records are each render's own (lights.learner.Learner), "
    "placeholders here",
    buffers=(buffer("learned_light_group", "int", "per light: its group, -1 if not in the tree",
                    count=lambda t, n: max(n, 1)),
             buffer("learned_grid", "float", "origin x, y, z, 1 / cell size, the table's nodes",
                    count=lambda t, n: 8),
             buffer("learned_rows", "int", "per cell: its row of learned_table (0: the tree's "
                    "own weights)", count=lambda t, n: LEARNED_CELLS),
             buffer("learned_table", "uchar", "per row: a factor on each node's importance",
                    count=lambda t, n: (LEARNED_ROWS + 1) * LEARNED_NODES),
             buffer("learned_records", "uint", "while the render learns: this work-item's "
                    "next-event outcomes, learned_capacity of them at most (NULL otherwise)",
                    writable=True, per_item="learned_capacity",
                    count=lambda t, n: RECORD_BUDGET_BYTES // 12),
             buffer("learned_values", "float", "while the render learns: each record's "
                    "estimate (luminance) and the ratio of the tree's pmf of its light to the "
                    "pmf it was chosen with", writable=True, per_item="2 * learned_capacity",
                    count=lambda t, n: RECORD_BUDGET_BYTES // 6)),
    build=_build_learned,
    # The layout (per light and per node's groups) and the table's upload copy; a render's
    # sums grow with the cells it sees (lights.learner.GroupSums).
    host_peak_bytes=lambda t, n: 40 * n + LEARNED_NODES * LEARNED_GROUPS
    + (LEARNED_ROWS + 1) * LEARNED_NODES + 4 * LEARNED_CELLS)


LIGHT_STRUCTURES = {s.name: s for s in (ALIAS, TREE, EMITTERS, LEARNED)}


def get(name: str) -> LightStructure:
    try:
        return LIGHT_STRUCTURES[name]
    except KeyError:
        raise ValueError(f"unknown light structure '{name}' "
                         f"(declared: {', '.join(LIGHT_STRUCTURES)})") from None


def build_structures(scene, names, bvh=None) -> dict[str, np.ndarray]:
    """{buffer name: array} of the structures `names` (float64 builds, float32 records);
    `bvh`: the scene's binary BVH if already built."""
    out = {}
    for name in dict.fromkeys(names):
        s = get(name)
        built = s.build(scene, bvh)
        if set(built) != {p.name for p in s.buffers}:
            raise AssertionError(f"structure {name} built {sorted(built)}, declares "
                                 f"{[p.name for p in s.buffers]}")
        out.update(built)
    return out
