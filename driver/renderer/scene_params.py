"""The render kernels' parameters, declared once and in order.

SCENE_PARAMS (geometry, materials, lights, camera, the light structures' buffers, scratch, the
scene's counts) is at once the head of render_pass's and render_pass_sums's parameter lists,
the fields of the device `Scene`, and what its fill (SCENE_FILL) copies; PASS_PARAMS follow,
then each kernel's outputs. The generated header (manylights.renderer.header) writes the C of
all of it, and the host (Renderer) passes its arguments through RENDER_PASS.args and
RENDER_PASS_SUMS.args, by name: an argument cannot land in the wrong place, and a parameter
added here is added to the kernels, the Scene and the host at once (a value the host does not
provide is a KeyError naming it). COUNTERS declares what each work-item counts.
"""

from __future__ import annotations

import re

import numpy as np

from manylights.accel.wide_bvh import (TRIANGLE_PACKET, WIDE_BVH_NODE, estimated_nodes,
                                       estimated_slots)
from manylights.lights.structures import LIGHT_STRUCTURES
from manylights.renderer.layout import Counter, Signature, buffer, scalar
from manylights.renderer.records import CAMERA, LIGHT, MATERIAL

# What each work-item counts, in order (struct Counters; Renderer.run_pass's totals).
COUNTERS = (
    Counter("shadow_rays", "shadow rays sent"),
    Counter("shadow_rays_blocked", "shadow rays that met an occluder before their light"),
    Counter("dropped_zero_distance", "light samples dropped: the point is on the light "
                                     "(distance 0)"),
    Counter("dropped_infinite_pdf", "light samples dropped: the solid-angle density "
                                    "overflows float32 (a light seen edge-on, a tiny light)"),
    Counter("learned_outcomes", "learned, while it learns: next-event outcomes recorded in "
                                "learned_records (beyond learned_capacity: those that did not "
                                "fit)"),
)

# The buffers every render reads, whatever its estimator.
GEOMETRY_BUFFERS = (
    buffer("tri_packets", TRIANGLE_PACKET, "the triangles, four a packet (accel.wide_bvh)",
           count=lambda t, n: estimated_slots(t) // 4 + 1),
    buffer("tri_material", "int", "each triangle's material, in packet-slot order",
           count=lambda t, n: estimated_slots(t)),
    buffer("tri_light", "int", "slot order; NO_LIGHT where the triangle does not emit",
           count=lambda t, n: estimated_slots(t)),
    buffer("nodes", WIDE_BVH_NODE, "the triangles' BVH, four children a node",
           count=lambda t, n: estimated_nodes(t)),
)
SCENE_BUFFERS = GEOMETRY_BUFFERS + (
    buffer("materials", MATERIAL),
    buffer("lights", LIGHT, count=lambda t, n: max(n, 1)),
    buffer("camera", CAMERA, "one", count=lambda t, n: 1),
)
# Sized per renderer (Renderer.max_items work-items), not per scene.
SCRATCH_BUFFERS = (
    buffer("cdf", "float", "contribution-cdf: this work-item's N floats", writable=True,
           per_item="CDF_SCRATCH ? num_lights : 0"),
)
SCENE_SCALARS = (
    scalar("num_triangles", "int"),
    scalar("num_lights", "int"),
    scalar("num_emitter_triangles", "int", "the emitter BVH's triangles"),
    scalar("learned_capacity", "uint", "learned_records' slots a work-item (0: not learning; "
                                       "set per launch, lights.learner.Recording)"),
)
STRUCTURE_BUFFERS = tuple(p for s in LIGHT_STRUCTURES.values() for p in s.buffers)

SCENE_PARAMS = SCENE_BUFFERS + STRUCTURE_BUFFERS + SCRATCH_BUFFERS + SCENE_SCALARS

PASS_PARAMS = (
    buffer("pixels", "uint", "the pass's pixels, one a work-item"),
    scalar("item0", "uint", "this launch's first item (a pass may launch in chunks)"),
    scalar("num_items", "uint", "this launch's items"),
    scalar("num_pixels", "uint", "the pass's items"),
    scalar("seed", "uint"),
    scalar("sample0", "uint", "the pass's first sample index"),
    scalar("num_samples", "uint", "samples per item"),
    buffer("item_range", "uint2", "per item (first sample, end), or NULL"),
)

RENDER_PASS = Signature("RENDER_PASS_PARAMS", SCENE_PARAMS + PASS_PARAMS + (
    buffer("out", "float", "sample k of item i at k * num_pixels + i (3 floats)",
           writable=True),
    buffer("counters_out", "uint", "COUNTERS_PER_ITEM per item", writable=True),
))

RENDER_PASS_SUMS = Signature("RENDER_PASS_SUMS_PARAMS", SCENE_PARAMS + PASS_PARAMS + (
    buffer("sum", "double", "(pixels, 3) sums", writable=True),
    buffer("sum_sq", "double", "(pixels, 3) sums of squares", writable=True),
    buffer("count", "ulong", "samples added, per pixel", writable=True),
    buffer("nonfinite", "uint", "per item: this pass's samples left out", writable=True),
    buffer("counters_out", "uint", "COUNTERS_PER_ITEM per item", writable=True),
    scalar("by_item", "uint", "1: sums indexed by the item's place, not its pixel"),
))

SCENE_SIGNATURE = Signature("SCENE_PARAMS", SCENE_PARAMS)


def scene_view(names, macro: str = "SCENE_VIEW_PARAMS") -> Signature:
    """The scene parameters `names` in SCENE_PARAMS's order: the parameters of a kernel that
    reads only part of the scene (its Scene's other fields are NULL or 0)."""
    names = set(names)
    unknown = names - set(SCENE_SIGNATURE.names)
    if unknown:
        raise KeyError(f"not scene parameters: {', '.join(sorted(unknown))}")
    # A per-item buffer's Scene field is offset by scalars its expression names: they come too.
    for p in SCENE_PARAMS:
        if p.name in names and p.per_item is not None:
            names |= {q.name for q in SCENE_PARAMS
                      if not q.buffer and re.search(rf"\b{q.name}\b", p.per_item)}
    return Signature(macro, [p for p in SCENE_PARAMS if p.name in names])


# What the ray-tracing kernels (cl/accel/trace_rays.cl) read.
GEOMETRY_VIEW = scene_view([p.name for p in GEOMETRY_BUFFERS] + ["num_triangles"],
                           "GEOMETRY_SCENE_PARAMS")


def scene_scalars(scene) -> dict:
    """The values of SCENE_SCALARS for a Scene."""
    return {"num_triangles": scene.num_triangles, "num_lights": len(scene.lights),
            "num_emitter_triangles": int((np.asarray(scene.tri_light) >= 0).sum()),
            "learned_capacity": 0}
