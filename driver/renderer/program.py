"""Assembling and building the OpenCL program for one scene and one estimator.

The program is the header generated from the host's declarations (manylights.renderer.header:
constants, stored structs, Scene, kernel parameters) followed by the cl/ files a render needs,
each preceded by a #line directive so compiler messages name our file and line; what the
scene does not use (light types, estimators, integrators) is left out by -D flags, and what
an estimator adds comes from its registry row (Estimator.program_parts). A program is cached
per process by (device, source hash, flags); pyopencl and PoCL cache the binaries on disk by
the same.
"""

from __future__ import annotations

import functools
import hashlib
import os
import re
from dataclasses import dataclass
from importlib import resources

from manylights.lights import registry as est
from manylights.errors import ManylightsError
from manylights.renderer.header import HEADER_NAME, header_text
from manylights.renderer.options import RenderOptions
from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_POINT, LIGHT_TRIANGLE, Scene

LIGHT_DEFINES = {LIGHT_PARALLELOGRAM: "HAVE_LIGHT_PARALLELOGRAM",
                 LIGHT_TRIANGLE: "HAVE_LIGHT_TRIANGLE",
                 LIGHT_POINT: "HAVE_LIGHT_POINT"}

# Files every render program uses, in dependency order, before the estimator's own files.
COMMON_HEAD = ["types.cl", "rng.cl", "accel/geometry.cl", "accel/bvh.cl", "renderer/camera.cl",
               "lights/point_on_light.cl", "lights/estimator.cl", "integrators/nee.cl"]


@functools.lru_cache(maxsize=None)
def cl_source(name: str) -> str:
    """The text of cl/<name>, read from the installed package (editable or wheel alike),
    once per process: every program's cache key hashes its whole source. An absolute path
    names a file outside the package (an estimator registered with its own source)."""
    if os.path.isabs(name):
        with open(name, encoding="utf-8") as f:
            return f.read()
    return resources.files("manylights.cl").joinpath(name).read_text(encoding="utf-8")


# Prepended to every program (tests' small ones too): inline versions of hot builtins, then
# the header generated from the host's declarations (constants, structs, Scene).
PRELUDE = "inline_builtins.cl"


def assemble(files: list[str]) -> str:
    parts = [f'#line 1 "{PRELUDE}"\n{cl_source(PRELUDE)}\n',
             f'#line 1 "{HEADER_NAME}"\n{header_text()}\n']
    for f in files:
        if f != PRELUDE:
            parts.append(f'#line 1 "{f}"\n{cl_source(f)}\n')
    return "".join(parts)


@dataclass(frozen=True)
class ProgramSpec:
    files: tuple[str, ...]
    defines: tuple[str, ...]
    structures: tuple[str, ...]   # host light structures the program reads
    notes: tuple[str, ...] = ()   # options that were adjusted, for the run record

    @property
    def options(self) -> list[str]:
        return ["-D" + d for d in self.defines]

    def source(self) -> str:
        return assemble(list(self.files))

    def cache_key(self) -> str:
        h = hashlib.sha256(self.source().encode())
        h.update("\0".join(self.defines).encode())
        return h.hexdigest()[:16]

    def has(self, define: str) -> bool:
        return any(d == define or d.startswith(define + "=") for d in self.defines)


# The direct integrator's BSDF rays use a BVH of the emitters alone (cl/integrators/direct.cl)
# unless nearly every triangle emits: then it would be the scene's BVH over again, in time
# and in memory (at 10^6 lights it cost 350 MB more at its peak). Measured, process CPU
# time, turn about: cornell-36 (0.71 of its triangles emit) 0.209 s with it, 0.248 s
# without; many-1000 (0.46) 0.119 s and 0.121 s; the same image either way.
EMITTER_BVH_MAX_SHARE = 0.9


def resolve_integrator(scene: Scene, options: RenderOptions) -> tuple[str, int]:
    integrator = options.integrator or scene.integrator
    if integrator == "direct":
        return integrator, 2
    depth = options.max_depth if options.max_depth is not None else scene.max_depth
    return integrator, depth


def render_program_spec(scene: Scene, options: RenderOptions | str) -> ProgramSpec:
    if isinstance(options, str):
        options = RenderOptions(estimator=options)
    options.validate()
    e = est.get(options.estimator)
    parts = e.program_parts(options)      # every estimator-dependent choice is its row's
    notes = []
    files = list(COMMON_HEAD) + list(parts.files)
    structures = list(parts.structures)
    defines = sorted(LIGHT_DEFINES[t] for t in scene.lights.present_types())
    defines += parts.defines
    integrator, max_depth = resolve_integrator(scene, options)
    files += [f"integrators/{integrator}.cl", "renderer/render_pass.cl"]
    defines.append("INTEGRATOR_" + integrator.upper())
    if integrator == "path":
        defines += [f"MAX_DEPTH={max_depth}", f"RR_DEPTH={options.rr_depth}"]
    has_area = bool(scene.lights.present_types() & {LIGHT_PARALLELOGRAM, LIGHT_TRIANGLE})
    if options.mis and not e.mis:
        notes.append(f"mis off: {e.name} has no tractable pmf to weight BSDF samples with")
    if options.mis and e.mis and has_area:
        defines.append("MIS")
        emitting = int((scene.tri_light >= 0).sum())
        if integrator == "direct" and emitting <= EMITTER_BVH_MAX_SHARE * scene.num_triangles:
            defines.append("EMITTER_BVH")
            structures.append("emitters")
    if options.shadow_rays != 1:
        defines.append(f"SHADOW_RAYS={options.shadow_rays}")
    if scene.hide_emitters:
        defines.append("HIDE_EMITTERS")
    return ProgramSpec(tuple(files), tuple(defines), tuple(dict.fromkeys(structures)),
                       tuple(notes))


_PROGRAMS = {}


def device_options(ctx) -> list[str]:
    """Build options that depend on the device rather than the scene: PoCL on a CPU gets
    cl/inline_builtins.cl's inline builtins (its own are calls there)."""
    import pyopencl as cl
    dev = ctx.devices[0]
    pocl_cpu = "Portable Computing Language" in dev.platform.name and bool(
        dev.type & cl.device_type.CPU)
    return ["-DINLINE_BUILTINS"] if pocl_cpu else []


def build(ctx, spec: ProgramSpec):
    """Build (or fetch from the cache) the program for this spec on ctx's device."""
    import pyopencl as cl
    extra = device_options(ctx)
    key = (ctx.int_ptr, spec.cache_key(), tuple(extra))
    prg = _PROGRAMS.get(key)
    if prg is None:
        try:
            prg = cl.Program(ctx, spec.source()).build(options=spec.options + extra)
        except cl.RuntimeError as e:
            # #line directives make the compiler name the cl/ file and line of each message.
            log = str(e).splitlines() or ["(no compiler log)"]
            first = next((ln for ln in log if re.search(r"\berror\b", ln)), log[0])
            raise ManylightsError(f"OpenCL build failed: {first.strip()}") from None
        _PROGRAMS[key] = prg
    return prg
