"""Mitsuba 3 as a peer: the same scene file, loaded by Mitsuba itself (the scene format is
a subset of Mitsuba's XML), rendered with its `direct` integrator (one emitter sample and
one BSDF sample, MIS, as our `direct`).

The host side is MitsubaPeer (a PeerProcess); the worker side runs under the Python that
has mitsuba (`python mitsuba_peer.py --serve`), with DRJIT_LIBLLVM_PATH pointing at a
libLLVM >= 16 for the `llvm_ad_rgb` variant (Debian 12's 14/15 crash Dr.Jit).

Emitters weighted by power: Mitsuba 3 picks the emitter for next-event estimation in
proportion to each emitter's `sampling_weight` (default 1: uniform). With weighting
"power", the worker loads the file once with an id on every area emitter, computes each
emitter's power from Mitsuba's own shape area and radiance (conversion.emitter_power:
area * pi * luminance, our `power` estimator's distribution), and loads it again with
those weights as `sampling_weight`. With hidden emitters, Mitsuba's camera rays pass
through an emitter (what is behind it shows), where ours stop on its black surface: the
benchmark keeps emitters visible for every renderer.
"""

from __future__ import annotations

import os
import re
import sys
import time

try:
    from . import conversion
    from .protocol import PeerProcess
except ImportError:   # run as a script by the Python that has mitsuba
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import conversion
    from protocol import PeerProcess

WORKER = os.path.abspath(__file__)


class MitsubaPeer(PeerProcess):
    def __init__(self, python: str, env: dict | None = None):
        super().__init__("Mitsuba 3", python, WORKER, env=env)

    def load(self, scene_path: str, variant: str, weighting: str, hide_emitters: bool,
             defines: dict | None = None) -> dict:
        return self.call({"op": "load", "scene": str(scene_path), "variant": variant,
                          "weighting": weighting, "hide_emitters": hide_emitters,
                          "defines": defines or {}})

    def render(self, spp: int, seed: int, out: str | None = None) -> dict:
        return self.call({"op": "render", "spp": spp, "seed": seed, "out": out})


# Mitsuba renders a launch's samples as one wavefront (pixels x spp lanes): bigger renders
# are several launches with seeds of their own, averaged (the independent sampler's samples
# are i.i.d., so this is the same estimator), all of it timed.
MAX_SPP_PER_LAUNCH = 128

EMITTER_TAG = re.compile(r"<emitter\b([^>]*?)(/?)>")
ID_PREFIX = "__peer_emitter_"


def tag_area_emitters(xml: str, weights: dict[str, float] | None = None) -> str:
    """The scene text with an id on every area emitter (`__peer_emitter_<k>`, k in document
    order) and, if `weights` maps those ids to numbers, a sampling_weight in each."""
    count = 0

    def edit(m: re.Match) -> str:
        nonlocal count
        attrs, closed = m.group(1), m.group(2)
        if not re.search(r'\btype\s*=\s*"area"', attrs):
            return m.group(0)
        if re.search(r"\bid\s*=", attrs):
            raise ValueError("an area emitter already has an id: cannot tag it")
        ident = f"{ID_PREFIX}{count}"
        count += 1
        head = f'<emitter{attrs} id="{ident}">'
        weight = "" if weights is None else f'<float name="sampling_weight" value="{weights[ident]:.9g}"/>'
        return head + weight + ("</emitter>" if closed else "")

    return EMITTER_TAG.sub(edit, xml)


# --- worker side (runs under mitsuba's Python) ----------------------------------------------

_state = {}


def _hello(_req):
    import mitsuba as mi
    return {"version": mi.__version__, "renderer": f"Mitsuba {mi.__version__}"}


def _load(req):
    import mitsuba as mi
    import numpy as np

    t0 = time.perf_counter()
    mi.set_variant(req["variant"])
    defines = {k: str(v) for k, v in (req.get("defines") or {}).items()}
    with open(req["scene"], encoding="utf-8") as f:
        text = f.read()
    if req["weighting"] == "power":
        tagged = tag_area_emitters(text)
        first = mi.load_string(tagged, **defines)
        weights = {}
        for shape in first.shapes():
            em = shape.emitter()
            if em is None:
                continue
            radiance = np.array(mi.traverse(em)["radiance.value"], np.float64).reshape(-1)
            area = float(np.array(shape.surface_area(), np.float64).reshape(-1)[0])
            weights[em.id()] = conversion.emitter_power(area, radiance)
        scene = mi.load_string(tag_area_emitters(text, weights), **defines)
        applied = sorted(float(em.sampling_weight()) for em in scene.emitters())
        if not np.allclose(applied, sorted(weights.values()), rtol=1e-5):
            raise RuntimeError("Mitsuba did not take the sampling weights")
    elif req["weighting"] == "uniform":
        scene = mi.load_string(text, **defines)
    else:
        raise ValueError(f"unknown weighting {req['weighting']!r}")
    integrator = mi.load_dict({"type": "direct", "hide_emitters": bool(req["hide_emitters"])})
    _state.update(scene=scene, integrator=integrator)
    return {"emitters": len(scene.emitters()), "variant": mi.variant(),
            "load_seconds": time.perf_counter() - t0}


def _render(req):
    import mitsuba as mi
    import numpy as np

    import drjit as dr

    spp, seed = int(req["spp"]), int(req["seed"])
    # Dr.Jit's kernel history times each kernel's execution apart from tracing and code
    # generation: the render-phase time, as our kernel seconds are ours.
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()   # empties the history
    t0 = time.perf_counter()
    total, done, launch = None, 0, 0
    while done < spp:
        k = min(MAX_SPP_PER_LAUNCH, spp - done)
        img = mi.render(_state["scene"], integrator=_state["integrator"], spp=k,
                        seed=seed if launch == 0 else (seed * 7919 + launch) % 2**31)
        part = np.array(img, np.float64) * k   # forces the (lazy) evaluation: timed
        total = part if total is None else total + part
        done += k
        launch += 1
    rgb = total / spp
    seconds = time.perf_counter() - t0
    kernels = dr.kernel_history()
    render_seconds = sum(k.get("execution_time", 0.0) for k in kernels) / 1000.0
    if req.get("out"):
        np.save(req["out"], rgb[..., :3].astype(np.float32))
    return {"seconds": seconds, "render_seconds": render_seconds, "kernels": len(kernels),
            "shape": list(rgb.shape)}


if __name__ == "__main__":
    from protocol import serve
    serve({"hello": _hello, "load": _load, "render": _render})
