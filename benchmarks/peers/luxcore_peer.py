"""LuxCoreRender (PyPI `pyluxcore`) as a peer: our scene rebuilt through pyluxcore, rendered
by PATHCPU with direct light only, light strategy DLS_CACHE (its direct-light-sampling
cache, LuxCore's many-light answer) or LOG_POWER.

The host side is LuxCorePeer (a PeerProcess); the worker side runs under the Python that
has pyluxcore (`python luxcore_peer.py --serve`) and parses the scene with manylights.

Conversion: one mesh per (material, light) slot (conversion.mesh_slots), `matte` materials
of the reflectance, and area lights as the `emission` of a black matte (radiance = colour x
gain / LUXCORE_RADIANCE_PER_GAIN, gain set, power and efficacy 0 so LuxCore does not
renormalise it; the factor is measured by the benchmark's calibration scene and reported).
Camera: `perspective` with the scene's look-at frame; LuxCore's field of view spans the
shorter image side. Film: box filter of one pixel (width 0.5, a half-width), the RGB output
(linear radiance, before any image pipeline), path depth 1 (direct light at the first hit),
no clamping, no denoiser, halt at the requested samples per pixel. LuxCore's triangle lights
emit on the front side only, as ours; its matte BSDF is two-sided (ours is one-sided: the
back of a surface lit from behind differs; the scenes here light the fronts).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

try:
    from . import conversion
    from .protocol import PeerProcess
except ImportError:   # run as a script by the Python that has pyluxcore
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import conversion
    from protocol import PeerProcess

WORKER = os.path.abspath(__file__)
LUXCORE_RADIANCE_PER_GAIN = 1.0


class LuxCorePeer(PeerProcess):
    def __init__(self, python: str, env: dict | None = None):
        super().__init__("LuxCore", python, WORKER, env=env)

    def load(self, scene_path: str, threads: int, light_strategy: str,
             radiance_per_gain: float = LUXCORE_RADIANCE_PER_GAIN) -> dict:
        return self.call({"op": "load", "scene": str(scene_path), "threads": threads,
                          "light_strategy": light_strategy, "radiance_per_gain": radiance_per_gain})

    def render(self, spp: int, seed: int, out: str | None = None) -> dict:
        return self.call({"op": "render", "spp": spp, "seed": seed, "out": out})


# --- worker side (runs under pyluxcore's Python) --------------------------------------------

_state = {}


def _hello(_req):
    import pyluxcore
    pyluxcore.Init(_quiet)
    return {"version": pyluxcore.Version(), "renderer": f"LuxCore {pyluxcore.Version()}"}


def _quiet(_msg):
    pass


def _vec(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def _load(req):
    import numpy as np
    import pyluxcore
    from manylights.scene.model import LIGHT_POINT
    from manylights.scene.mitsuba_xml import load_scene

    t0 = time.perf_counter()
    scene = load_scene(req["scene"])
    if LIGHT_POINT in scene.lights.present_types():
        raise ValueError("point lights are not converted to LuxCore")
    slots = conversion.mesh_slots(scene)
    lx = pyluxcore.Scene()
    props = pyluxcore.Properties()
    cam = conversion.luxcore_camera(scene.sensor)
    w, h = scene.sensor.width, scene.sensor.height
    props.SetFromString(
        f'scene.camera.type = "perspective"\n'
        f'scene.camera.lookat.orig = {_vec(cam["origin"])}\n'
        f'scene.camera.lookat.target = {_vec(cam["target"])}\n'
        f'scene.camera.up = {_vec(cam["up"])}\n'
        f'scene.camera.fieldofview = {cam["fov"]:.9g}\n'
        f'scene.camera.screenwindow = {_vec(cam["screenwindow"])}\n')
    k = float(req["radiance_per_gain"])
    for i, (m, light) in enumerate(slots.slots):
        refl = scene.materials[m].reflectance
        text = f'scene.materials.mat{i}.type = "matte"\nscene.materials.mat{i}.kd = {_vec(refl)}\n'
        if light >= 0:
            colour, strength = conversion.cycles_strength(scene.lights.emission[light], k)
            text += (f"scene.materials.mat{i}.emission = {_vec(colour)}\n"
                     f"scene.materials.mat{i}.emission.gain = {_vec([strength] * 3)}\n"
                     f"scene.materials.mat{i}.emission.power = 0\n"
                     f"scene.materials.mat{i}.emission.efficency = 0\n")
        faces = np.nonzero(slots.face_slot == i)[0]
        verts = slots.vertices[slots.faces[faces]].reshape(-1, 3)
        tris = np.arange(len(verts)).reshape(-1, 3)
        lx.DefineMesh(f"mesh{i}", [tuple(map(float, v)) for v in verts],
                      [tuple(map(int, t)) for t in tris], None, None, None, None)
        text += f'scene.objects.obj{i}.shape = "mesh{i}"\nscene.objects.obj{i}.material = "mat{i}"\n'
        props.SetFromString(text)
    lx.Parse(props)
    # The DLS cache is kept in a file (LuxCore's persistent cache): the warm-up session
    # builds and saves it, later sessions load it, as our light structures are built once
    # per scene, outside the timed renders. Sampling stays unbiased: the cache only guides
    # which light is sampled.
    cache_dir = tempfile.mkdtemp(prefix="luxcore-peer-")
    _state.update(scene=lx, width=w, height=h, threads=int(req["threads"]),
                  strategy=req["light_strategy"],
                  cache_file=os.path.join(cache_dir, "dls.cache"))
    return {"lights": len(scene.lights), "slots": len(slots.slots),
            "load_seconds": time.perf_counter() - t0}


def _render(req):
    import numpy as np
    import pyluxcore

    w, h = _state["width"], _state["height"]
    cfg = pyluxcore.Properties()
    cfg.SetFromString(
        'renderengine.type = "PATHCPU"\n'
        'sampler.type = "SOBOL"\n'
        f'native.threads.count = {_state["threads"]}\n'
        f'lightstrategy.type = "{_state["strategy"]}"\n'
        + (f'lightstrategy.persistent.file = "{_state["cache_file"]}"\n'
           if _state["strategy"] == "DLS_CACHE" else "") +
        "path.pathdepth.total = 1\npath.pathdepth.diffuse = 1\n"
        "path.pathdepth.glossy = 1\npath.pathdepth.specular = 1\n"
        "path.clamping.variance.maxvalue = 0\n"
        "path.forceblackbackground.enable = 1\n"
        f"film.width = {w}\nfilm.height = {h}\n"
        'film.filter.type = "BOX"\nfilm.filter.width = 0.5\n'
        f"batch.haltspp = {int(req['spp'])}\n"
        f"renderengine.seed = {int(req['seed']) % 2**31 + 1}\n"
        'film.imagepipelines.0.0.type = "TONEMAP_LINEAR"\n'
        "film.imagepipelines.0.0.scale = 1\n")
    t0 = time.perf_counter()
    config = pyluxcore.RenderConfig(cfg, _state["scene"])
    session = pyluxcore.RenderSession(config)
    session.Start()
    while not session.HasDone():
        time.sleep(0.002)
        session.UpdateStats()
    seconds = time.perf_counter() - t0
    session.UpdateStats()
    stats = session.GetStats()
    passes = int(stats.Get("stats.renderengine.pass").GetInt())
    engine_seconds = float(stats.Get("stats.renderengine.time").GetFloat())
    if passes != int(req["spp"]):
        raise RuntimeError(f"LuxCore rendered {passes} spp, not {req['spp']}")
    # Two times: the call's wall time (the session's creation, start and run: what a user
    # waits for) and LuxCore's own render-engine time (the render phase, without the
    # session's preprocessing, the DLS cache loaded from its file among it).
    reply = {"seconds": seconds, "render_seconds": engine_seconds, "spp_done": passes}
    if req.get("out"):
        buf = np.zeros(w * h * 3, np.float32)
        session.GetFilm().GetOutputFloat(pyluxcore.FilmOutputType.RGB, buf)
        np.save(req["out"], buf.reshape(h, w, 3)[::-1])   # LuxCore's film rows run bottom-up
    session.Stop()
    return reply


if __name__ == "__main__":
    from protocol import serve
    serve({"hello": _hello, "load": _load, "render": _render})
    os._exit(0)   # pyluxcore's threads abort the interpreter's own shutdown
