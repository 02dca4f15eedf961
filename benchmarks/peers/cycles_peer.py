"""Cycles (PyPI `bpy`) as a peer: our scene rebuilt through bpy, rendered on the CPU with
direct light only.

The host side is CyclesPeer (a PeerProcess); the worker side runs under the Python that has
bpy (`python cycles_peer.py --serve`) and parses the scene file with manylights itself, so
both renderers start from the same parsed Scene.

Conversion (see conversion.py for the pure parts):
- triangles as one flat-shaded mesh, a material per (material, light) pair;
- diffuse: a Diffuse BSDF (roughness 0: Lambert) of the reflectance, black on the back
  side unless two-sided (our and Mitsuba's one-sided BSDF), through a Mix Shader on
  Geometry > Backfacing;
- area lights: an Emission shader of the light's radiance (colour and strength from
  conversion.cycles_strength), on the front side only (Mix Shader on Backfacing; the
  material's emission sampling is FRONT, so NEE and the light tree treat it as one-sided),
  and, with hidden emitters, not seen by camera rays (Light Path > Is Camera Ray): the
  surface stays there and black, as Mitsuba's hide_emitters. The Mix Shader's factor is a
  node, but its second input is empty, so Cycles' emission estimate (what its light tree
  and light distribution weight by) is the Emission node's constant colour x strength;
- the world is black and not sampled; point lights are not converted (an error).

Render settings, the conventions of the comparison: Cycles, CPU, threads = the machine's
cores, max bounces 0 (direct light at the first hit, plus what the camera sees), light
tree on or off, box pixel filter of width 1 pixel, no clamping, no denoising, no adaptive
sampling, no path guiding, film exposure 1, persistent data (a second render does not sync
the scene again), EXR float output (scene linear: no view transform reaches it). Cycles'
default sampling pattern (tabulated Sobol) and its light threshold (0.01, a Russian
roulette on weak light samples: unbiased) are kept, as a user would have them.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

try:
    from . import conversion
    from .protocol import PeerProcess
except ImportError:   # run as a script by the Python that has bpy
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import conversion
    from protocol import PeerProcess

WORKER = os.path.abspath(__file__)


class CyclesPeer(PeerProcess):
    def __init__(self, python: str, env: dict | None = None):
        super().__init__("Cycles", python, WORKER, env=env)

    def load(self, scene_path: str, hide_emitters: bool, threads: int,
             radiance_per_strength: float = conversion.CYCLES_RADIANCE_PER_STRENGTH,
             defines: dict | None = None) -> dict:
        return self.call({"op": "load", "scene": str(scene_path), "hide_emitters": hide_emitters,
                          "threads": threads, "radiance_per_strength": radiance_per_strength,
                          "defines": defines or {}})

    def render(self, spp: int, seed: int, light_tree: bool, out: str | None = None) -> dict:
        return self.call({"op": "render", "spp": spp, "seed": seed, "light_tree": light_tree,
                          "out": out})


# --- worker side (runs under the peer's Python) ---------------------------------------------

_state = {}


def _hello(_req):
    import bpy
    return {"version": bpy.app.version_string, "renderer": f"Blender {bpy.app.version_string} Cycles"}


def _node(tree, kind, **inputs):
    n = tree.nodes.new(kind)
    for k, v in inputs.items():
        n.inputs[k].default_value = v
    return n


def _front_only(tree, shader_socket, hide_from_camera: bool):
    """Mix Shader: `shader_socket` on front faces (and, if hide_from_camera, for rays other
    than camera rays), nothing (black) otherwise; returns the Mix Shader's output."""
    geo = tree.nodes.new("ShaderNodeNewGeometry")
    fac = geo.outputs["Backfacing"]
    if hide_from_camera:
        path = tree.nodes.new("ShaderNodeLightPath")
        mx = tree.nodes.new("ShaderNodeMath")
        mx.operation = "MAXIMUM"
        tree.links.new(fac, mx.inputs[0])
        tree.links.new(path.outputs["Is Camera Ray"], mx.inputs[1])
        fac = mx.outputs[0]
    mix = tree.nodes.new("ShaderNodeMixShader")
    tree.links.new(fac, mix.inputs["Fac"])
    tree.links.new(shader_socket, mix.inputs[1])   # input 2 left empty: no closure, black
    return mix.outputs[0]


def _material(name, reflectance, twosided, radiance, hide_emitters, radiance_per_strength):
    import bpy
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    surface = None
    if max(reflectance) > 0:
        diffuse = _node(tree, "ShaderNodeBsdfDiffuse", Color=(*reflectance, 1.0), Roughness=0.0)
        surface = diffuse.outputs[0] if twosided else _front_only(tree, diffuse.outputs[0], False)
    if radiance is not None:
        colour, strength = conversion.cycles_strength(radiance, radiance_per_strength)
        emission = _node(tree, "ShaderNodeEmission", Color=(*colour, 1.0), Strength=strength)
        light = _front_only(tree, emission.outputs[0], hide_emitters)
        mat.cycles.emission_sampling = "FRONT"
        if surface is None:
            surface = light
        else:
            add = tree.nodes.new("ShaderNodeAddShader")
            tree.links.new(surface, add.inputs[0])
            tree.links.new(light, add.inputs[1])
            surface = add.outputs[0]
    else:
        mat.cycles.emission_sampling = "NONE"
    if surface is not None:
        tree.links.new(surface, out.inputs["Surface"])
    return mat


def _load(req):
    import bpy
    import mathutils
    import numpy as np
    from manylights.scene.model import LIGHT_POINT
    from manylights.scene.mitsuba_xml import load_scene

    t0 = time.perf_counter()
    scene = load_scene(req["scene"], defines=req.get("defines") or None)
    if LIGHT_POINT in scene.lights.present_types():
        raise ValueError("point lights are not converted to Cycles")
    hide = bool(req["hide_emitters"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bs = bpy.context.scene
    bs.render.engine = "CYCLES"

    slots = conversion.mesh_slots(scene)
    mesh = bpy.data.meshes.new("scene")
    mesh.from_pydata(slots.vertices.tolist(), [], slots.faces.tolist())
    for i, (m, light) in enumerate(slots.slots):
        material = scene.materials[m]
        radiance = scene.lights.emission[light] if light >= 0 else None
        mesh.materials.append(_material(f"slot{i}", [float(x) for x in material.reflectance],
                                        material.twosided, radiance, hide,
                                        float(req["radiance_per_strength"])))
    mesh.polygons.foreach_set("material_index", slots.face_slot.astype(np.int32))
    mesh.polygons.foreach_set("use_smooth", np.zeros(len(slots.faces), bool))
    mesh.update()
    obj = bpy.data.objects.new("scene", mesh)
    bs.collection.objects.link(obj)

    cam_spec = conversion.blender_camera(scene.sensor)
    cam = bpy.data.cameras.new("camera")
    cam.sensor_fit = "HORIZONTAL"
    cam.angle = cam_spec.angle_x
    cam.clip_start, cam.clip_end = 1e-4, 1e6
    cam_obj = bpy.data.objects.new("camera", cam)
    cam_obj.matrix_world = mathutils.Matrix(cam_spec.matrix_world.tolist())   # rows
    bs.collection.objects.link(cam_obj)
    bs.camera = cam_obj

    world = bpy.data.worlds.new("black")
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    if bg is not None:
        bg.inputs["Color"].default_value = (0, 0, 0, 1)
        bg.inputs["Strength"].default_value = 0.0
    world.cycles.sampling_method = "NONE"
    bs.world = world

    r = bs.render
    r.resolution_x, r.resolution_y = cam_spec.width, cam_spec.height
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.threads_mode = "FIXED"
    r.threads = int(req["threads"])
    r.use_persistent_data = True
    r.use_motion_blur = False
    r.film_transparent = False
    r.image_settings.file_format = "OPEN_EXR"
    r.image_settings.color_depth = "32"
    r.image_settings.exr_codec = "NONE"
    try:
        bs.view_settings.view_transform = "Standard"
        bs.view_settings.look = "None"
    except TypeError:   # no OCIO config in this build: EXR output is linear regardless
        pass
    bs.view_settings.exposure = 0.0
    bs.view_settings.gamma = 1.0

    c = bs.cycles
    c.device = "CPU"
    c.max_bounces = 0
    c.diffuse_bounces = c.glossy_bounces = c.transmission_bounces = 0
    c.volume_bounces = c.transparent_max_bounces = 0
    c.caustics_reflective = c.caustics_refractive = False
    c.pixel_filter_type = "BOX"
    c.filter_width = 1.0
    c.sample_clamp_direct = c.sample_clamp_indirect = 0.0
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.use_guiding = False
    c.film_exposure = 1.0
    c.use_animated_seed = False
    _state.update(scene=bs, width=cam_spec.width, height=cam_spec.height,
                  tmp=tempfile.mkdtemp(prefix="cycles-peer-"))
    return {"lights": len(scene.lights), "triangles": scene.num_triangles,
            "slots": len(slots.slots), "load_seconds": time.perf_counter() - t0}


def _render(req):
    import bpy
    import numpy as np
    import OpenImageIO as oiio

    bs = _state["scene"]
    bs.cycles.samples = int(req["spp"])
    bs.cycles.seed = int(req["seed"])
    bs.cycles.use_light_tree = bool(req["light_tree"])
    # With persistent data, a render whose depsgraph saw no change is skipped (the old
    # Render Result stays): tag the scene so the new settings are rendered.
    bs.update_tag()
    bpy.context.view_layer.update()
    t0 = time.perf_counter()
    bpy.ops.render.render(write_still=False)
    seconds = time.perf_counter() - t0
    reply = {"seconds": seconds}
    if req.get("out"):
        exr = os.path.join(_state["tmp"], "render.exr")
        bpy.data.images["Render Result"].save_render(exr)
        inp = oiio.ImageInput.open(exr)
        spec = inp.spec()
        data = np.asarray(inp.read_image(oiio.FLOAT)).reshape(spec.height, spec.width, -1)
        names = list(spec.channelnames)
        inp.close()
        rgb = np.stack([data[..., names.index(ch)] for ch in "RGB"], axis=-1)
        np.save(req["out"], rgb.astype(np.float32))
        reply["shape"] = list(rgb.shape)
    return reply


if __name__ == "__main__":
    from protocol import serve
    serve({"hello": _hello, "load": _load, "render": _render})
