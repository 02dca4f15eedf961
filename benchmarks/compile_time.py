"""Compile time of the render program, cold and warm, per estimator, and what compile-time
specialisation (-D flags for exactly what the scene uses) buys against a generic program.

    python benchmarks/compile_time.py [--quick] [--json OUT.json]

PoCL compiles in two steps: `Program.build` (front end, ~0.5 s) and machine code at a
kernel's first launch for a local size. Both are timed, in a fresh process per measurement:
- cold: an empty PoCL cache (POCL_CACHE_DIR a new temporary folder) and pyopencl's cache
  off (PYOPENCL_NO_CACHE=1);
- warm: a second process on the same PoCL cache (pyopencl's cache still off, so the figure
  is PoCL's cache alone; the CLI also has pyopencl's).
"first launch" is the first one-sample pass over a 32x32 film less the median of the next
three: the machine-code generation. PoCL's one-time start in a process is measured first,
on a one-line kernel, so that each program's row is its own.

Specialisation: the per-scene program has HAVE_LIGHT_* flags only for the light types the
scene has (cornell-36: parallelograms). The generic program is the same with every light
type compiled in (HAVE_LIGHT_PARALLELOGRAM, _TRIANGLE, _POINT), the estimator still chosen
by -D: the kernels choose the estimator, integrator and MIS at compile time, and making them
run-time choices would need kernel changes, so the generic program here spans the light
types only. Its compile time is measured as above, and its render speed beside the
specialised program's in one process (warm, median of repeats, interleaved), with a check
that both render the same image.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import machine, median, section, print_and_save  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "scenes" / "cornell-36.xml"
ALL_LIGHT_TYPES = ("HAVE_LIGHT_PARALLELOGRAM", "HAVE_LIGHT_POINT", "HAVE_LIGHT_TRIANGLE")

# (label, RenderOptions fields): the default program first.
PROGRAMS = [
    ("uniform (default)", {"estimator": "uniform"}),
    ("all", {"estimator": "all"}),
    ("power", {"estimator": "power"}),
    ("contribution", {"estimator": "contribution"}),
    ("contribution-cdf", {"estimator": "contribution-cdf"}),
    ("tree", {"estimator": "tree"}),
    ("ris (power)", {"estimator": "ris", "ris_source": "power"}),
    ("ris (tree)", {"estimator": "ris", "ris_source": "tree"}),
]
QUICK_PROGRAMS = ("uniform (default)", "tree", "ris (power)")
GENERIC = ("uniform (default)", "tree")   # also compiled generic


def generic_spec(spec):
    """The same program with every light type compiled in."""
    from manylights.renderer.program import ProgramSpec
    extra = tuple(d for d in ALL_LIGHT_TYPES if d not in spec.defines)
    return ProgramSpec(spec.files, spec.defines + extra, spec.structures, spec.notes)


def make_renderer(scene, options, device_scene, generic: bool):
    """A Renderer for `options`, its program specialised (the renderer's own) or generic.
    The generic one goes through manylights.renderer.passes's program-spec function, replaced for the
    construction only (the Renderer has no argument for a spec of one's own)."""
    import manylights.renderer.passes as R
    if not generic:
        return R.Renderer(scene, options, device_scene=device_scene)
    own = R.render_program_spec
    R.render_program_spec = lambda s, o: generic_spec(own(s, o))
    try:
        return R.Renderer(scene, options, device_scene=device_scene)
    finally:
        R.render_program_spec = own


def _startup(ds) -> dict:
    """PoCL's one-time costs in a process (loading its compiler and kernel library), paid by
    whichever program is built first: measured on a one-line kernel, so that the rows after
    it are each program's own."""
    import pyopencl as cl
    t0 = time.perf_counter()
    prg = cl.Program(ds.ctx, "kernel void noop(global int *x) { x[get_global_id(0)] = 1; }").build()
    build = time.perf_counter() - t0
    buf = cl.Buffer(ds.ctx, cl.mem_flags.WRITE_ONLY, 64 * 4)
    k = cl.Kernel(prg, "noop")
    k.set_args(buf)
    t1 = time.perf_counter()
    cl.enqueue_nd_range_kernel(ds.queue, k, (64,), (64,))
    ds.queue.finish()
    first = time.perf_counter() - t1
    return {"program": "PoCL start-up (a one-line kernel)", "generic": False, "defines": "",
            "build_seconds": build, "first_launch_seconds": first, "total_seconds": build + first}


def _worker(config: dict) -> dict:
    """In a fresh process: build each program, time its build and its first launch."""
    t0 = time.perf_counter()
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.passes import DeviceScene
    from manylights.scene.mitsuba_xml import load_scene
    import_seconds = time.perf_counter() - t0
    scene = load_scene(CORNELL)
    scene.sensor.width = scene.sensor.height = 32
    t0 = time.perf_counter()
    ds = DeviceScene(scene)
    context_seconds = time.perf_counter() - t0
    out = [_startup(ds)]
    for label, fields, generic in config["programs"]:
        r = make_renderer(scene, RenderOptions(**fields), ds, generic)
        t1 = time.perf_counter()
        r.run_pass(0, 0, 1)
        first = time.perf_counter() - t1
        later = []
        for k in range(3):
            t2 = time.perf_counter()
            r.run_pass(1, 1 + k, 1)
            later.append(time.perf_counter() - t2)
        second = median(later)
        out.append({"program": label, "generic": generic, "defines": " ".join(r.spec.options),
                    "build_seconds": r.compile_seconds, "first_launch_seconds": first - second,
                    "total_seconds": r.compile_seconds + first - second})
    return {"import_seconds": import_seconds, "context_seconds": context_seconds,
            "programs": out}


def _spawn(config: dict, cache_dir: str) -> dict:
    env = dict(os.environ, POCL_CACHE_DIR=cache_dir, PYOPENCL_NO_CACHE="1")
    p = subprocess.run([sys.executable, __file__, "--worker", json.dumps(config)], env=env,
                       capture_output=True, text=True, timeout=900)
    if p.returncode != 0:
        raise RuntimeError(f"compile worker failed: {p.stderr.strip().splitlines()[-1:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def specialisation_speed(quick: bool) -> list[dict]:
    """Samples per second of the specialised and the generic program, warm, interleaved."""
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.passes import DeviceScene
    from manylights.renderer.loop import render
    from manylights.scene.mitsuba_xml import load_scene
    scene = load_scene(CORNELL)
    size, spp, repeats = (96, 4, 3) if quick else (256, 16, 5)
    scene.sensor.width = scene.sensor.height = size
    ds = DeviceScene(scene)
    rows = []
    for label, fields in PROGRAMS:
        if label not in GENERIC:
            continue
        opts = RenderOptions(**fields)
        rs = {g: make_renderer(scene, opts, ds, g) for g in (False, True)}
        images = {g: render(scene, opts, spp=1, renderer=r).mean for g, r in rs.items()}
        times = {False: [], True: []}
        for i in range(repeats):
            for g, r in rs.items():
                m = render(scene, opts, spp=spp, seed=i + 1, renderer=r).metadata
                times[g].append(m["kernel_seconds"])
        samples = size * size * spp
        s_spec, s_gen = samples / median(times[False]), samples / median(times[True])
        rows.append({"program": label, "specialised M samples/s": s_spec / 1e6,
                     "generic M samples/s": s_gen / 1e6, "specialised / generic": s_spec / s_gen,
                     "same image": bool(np.array_equal(images[False], images[True]))})
    return rows


def run(quick: bool = False) -> dict:
    labels = [p for p in PROGRAMS if not quick or p[0] in QUICK_PROGRAMS]
    programs = [[label, fields, False] for label, fields in labels]
    programs += [[label, fields, True] for label, fields in labels if label in GENERIC]
    config = {"programs": programs}
    with tempfile.TemporaryDirectory(prefix="pocl-cold-") as cache:
        cold = _spawn(config, cache)
        warm = _spawn(config, cache)
    rows = []
    for c, w in zip(cold["programs"], warm["programs"]):
        rows.append({"program": c["program"] + (" (generic)" if c["generic"] else ""),
                     "cold build s": c["build_seconds"], "cold first launch s": c["first_launch_seconds"],
                     "cold total s": c["total_seconds"], "warm build s": w["build_seconds"],
                     "warm first launch s": w["first_launch_seconds"], "warm total s": w["total_seconds"]})
    speed = specialisation_speed(quick)
    notes = [f"One process per column set (cold: empty POCL_CACHE_DIR and PYOPENCL_NO_CACHE=1; "
             f"warm: a second process on that PoCL cache); programs built in the order listed, "
             f"in one process: importing manylights took {cold['import_seconds']:.2f} s and the "
             f"OpenCL context and scene upload {cold['context_seconds']:.2f} s (cold process).",
             "generic = every light type compiled in (HAVE_LIGHT_PARALLELOGRAM, _TRIANGLE, "
             "_POINT); the estimator, integrator and MIS are compile-time choices in the "
             "kernels, so a program generic in those is not expressible without kernel changes.",
             "Render speed: cornell-36, direct, kernel seconds, median of repeats, specialised "
             "and generic renderers interleaved in one process."]
    for c in cold["programs"]:
        if c["defines"]:
            notes.append(f"{c['program']}{' (generic)' if c['generic'] else ''}: {c['defines']}")
    return section("Compile time (cold and warm) and specialisation", rows, notes,
                   tables=[{"title": "Specialised against generic program, render speed",
                            "rows": speed}], cold=cold, warm=warm, machine=machine())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(json.loads(args.worker))))
        return 0
    res = run(args.quick)
    return print_and_save(res, args.json)


if __name__ == "__main__":
    sys.exit(main())
