"""Assembling and building the OpenCL program for one scene and one estimator.

The program is the concatenation of the cl/ files a render needs, each preceded by a #line
directive so compiler messages name our file and line; what the scene does not use (light
types, estimators, integrators) is left out by -D flags. A program is cached per process by
(device, source hash, flags); pyopencl and PoCL cache the binaries on disk by the same.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from importlib import resources

from . import estimators as est
from .errors import ManylightsError
from .scene import LIGHT_PARALLELOGRAM, LIGHT_POINT, LIGHT_TRIANGLE, Scene

LIGHT_DEFINES = {LIGHT_PARALLELOGRAM: "HAVE_LIGHT_PARALLELOGRAM",
                 LIGHT_TRIANGLE: "HAVE_LIGHT_TRIANGLE",
                 LIGHT_POINT: "HAVE_LIGHT_POINT"}

# Files every render program uses, in dependency order, around the estimator's own file.
COMMON_HEAD = ["types.cl", "rng.cl", "geometry.cl", "bvh.cl", "camera.cl", "lights.cl", "nee.cl"]


def cl_source(name: str) -> str:
    """The text of cl/<name>, read from the installed package (editable or wheel alike)."""
    return resources.files("manylights.cl").joinpath(name).read_text(encoding="utf-8")


def assemble(files: list[str]) -> str:
    parts = []
    for f in files:
        parts.append(f'#line 1 "{f}"\n{cl_source(f)}\n')
    return "".join(parts)


@dataclass(frozen=True)
class ProgramSpec:
    files: tuple[str, ...]
    defines: tuple[str, ...]

    @property
    def options(self) -> list[str]:
        return ["-D" + d for d in self.defines]

    def source(self) -> str:
        return assemble(list(self.files))

    def cache_key(self) -> str:
        h = hashlib.sha256(self.source().encode())
        h.update("\0".join(self.defines).encode())
        return h.hexdigest()[:16]


def render_program_spec(scene: Scene, estimator: str) -> ProgramSpec:
    e = est.get(estimator)
    files = list(COMMON_HEAD) + [e.source]
    if e.selects_one:
        files.append("estimators/select_one.cl")
    integrator = scene.integrator
    if integrator != "direct":
        raise ManylightsError(f"integrator '{integrator}' is not implemented yet (use 'direct')")
    files += [f"integrators/{integrator}.cl", "render.cl"]
    defines = sorted(LIGHT_DEFINES[t] for t in scene.lights.present_types())
    defines.append(est.define_name(estimator))
    defines.append("INTEGRATOR_" + integrator.upper())
    if scene.hide_emitters:
        defines.append("HIDE_EMITTERS")
    return ProgramSpec(tuple(files), tuple(defines))


_PROGRAMS = {}


def build(ctx, spec: ProgramSpec):
    """Build (or fetch from the cache) the program for this spec on ctx's device."""
    import pyopencl as cl
    key = (ctx.int_ptr, spec.cache_key())
    prg = _PROGRAMS.get(key)
    if prg is None:
        try:
            prg = cl.Program(ctx, spec.source()).build(options=spec.options)
        except cl.RuntimeError as e:
            # #line directives make the compiler name the cl/ file and line of each message.
            log = str(e).splitlines() or ["(no compiler log)"]
            first = next((ln for ln in log if re.search(r"\berror\b", ln)), log[0])
            raise ManylightsError(f"OpenCL build failed: {first.strip()}") from None
        _PROGRAMS[key] = prg
    return prg
