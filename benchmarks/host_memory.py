"""Peak host memory per triangle and per light: loading a scene file, building its BVH and
uploading it, building the light structures, for growing sizes; bytes per triangle and per
light by a linear fit, beside the model manylights.renderer.memory uses to refuse scenes that cannot
fit.

    python benchmarks/host_memory.py [--quick] [--json OUT.json]

Each size is measured in fresh subprocesses, after the OpenCL context exists (its fixed
cost is not the scene's):
- the peak resident memory (VmHWM, reset once the OpenCL context exists, so that the
  imports' and PoCL's start-up peaks do not hide the scene's), in a process without
  tracemalloc, less the resident memory before the parse, after each stage — parsing the scene file (manylights.scene.mitsuba_xml.load_scene),
  DeviceScene (the BVH build and the upload), DeviceScene.ensure_structures("alias",
  "tree") — which also counts what PoCL allocates outside Python (on a CPU device its
  buffers are host memory);
- tracemalloc (numpy's arrays and Python's objects), in a second process, started after
  the parse: the peak of each later stage on top of the parsed scene's arrays.

Triangles: a binary PLY heightfield of T triangles and one rectangle light. Lights: the
generator's scenes (manylights generate) of N square lights over a floor with three boxes;
each light is also two triangles of geometry, so "per light" includes its share of the BVH.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import machine, section, print_and_save  # noqa: E402

MiB = float(1 << 20)


def sizes(quick: bool) -> dict:
    if quick:
        return {"triangles": [20_000, 80_000, 200_000], "lights": [1_000, 3_000, 8_000]}
    return {"triangles": [10_000, 100_000, 300_000, 1_000_000],
            "lights": [1_000, 10_000, 30_000, 100_000]}


def write_heightfield_ply(path: Path, num_triangles: int) -> int:
    """A k x k-quad heightfield (2 k^2 ~ num_triangles triangles) as binary PLY."""
    k = max(1, int(round((num_triangles / 2) ** 0.5)))
    x, z = np.meshgrid(np.linspace(-1, 1, k + 1), np.linspace(-1, 1, k + 1), indexing="ij")
    y = 0.2 * np.sin(4 * x) * np.cos(3 * z)
    verts = np.stack([x, y, z], axis=-1).reshape(-1, 3).astype("<f4")
    idx = np.arange((k + 1) ** 2, dtype=np.int64).reshape(k + 1, k + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, d, c], -1).reshape(-1, 3),
                            np.stack([a, c, b], -1).reshape(-1, 3)])
    rec = np.zeros(faces.shape[0], [("n", "u1"), ("v", "<i4", (3,))])
    rec["n"], rec["v"] = 3, faces
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {verts.shape[0]}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {faces.shape[0]}\n"
              "property list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(verts.tobytes())
        f.write(rec.tobytes())
    return int(faces.shape[0])


MESH_SCENE = """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0 2 3" target="0 0 0" up="0 1 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/></film>
  </sensor>
  <bsdf type="diffuse" id="grey"><rgb name="reflectance" value="0.5 0.5 0.5"/></bsdf>
  <shape type="ply"><string name="filename" value="{ply}"/><ref id="grey"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/>
    <scale value="0.2"/><translate y="1.5"/></transform>
    <emitter type="area"><rgb name="radiance" value="10 10 10"/></emitter></shape>
</scene>
"""


def make_scene_file(kind: str, size: int, folder: Path) -> Path:
    if kind == "triangles":
        write_heightfield_ply(folder / "mesh.ply", size)
        path = folder / "mesh.xml"
        path.write_text(MESH_SCENE.format(ply="mesh.ply"))
    else:
        from manylights.scene.generate import ManyLightsSpec, many_lights_xml
        path = folder / "lights.xml"
        path.write_text(many_lights_xml(ManyLightsSpec(lights=size, seed=1, width=32, height=32)))
    return path


def scene_array_bytes(scene) -> int:
    """Bytes of the arrays a parsed Scene holds (what it keeps of the parse)."""
    arrays = [scene.triangles, scene.tri_material, scene.tri_light, scene.lights.type,
              scene.lights.p, scene.lights.e1, scene.lights.e2, scene.lights.emission]
    return int(sum(a.nbytes for a in arrays))


def _status_bytes(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def reset_peak_rss() -> bool:
    """Reset the kernel's record of this process's peak resident memory (Linux >= 4.0:
    '5' to /proc/self/clear_refs), so that a later peak is the scene's and not that of
    the imports or the OpenCL start-up before it. False where it cannot be reset."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _status_bytes("VmHWM") is not None
    except OSError:
        return False


def current_rss() -> int:
    rss = _status_bytes("VmRSS")
    return rss if rss is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def peak_rss() -> int:
    """Peak resident bytes since the last reset (VmHWM), else since the process began."""
    hwm = _status_bytes("VmHWM")
    return hwm if hwm is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _worker(path: str, traced: bool) -> dict:
    """Parse, then build. Traced: tracemalloc starts after the parse (tracing the parser's
    many small objects would make it several times slower) and each later stage's peak is
    counted on top of the parsed scene's arrays. Untraced: the peak resident memory after
    each stage, reset after the OpenCL start-up, less the resident memory then."""
    import gc
    import tracemalloc
    from manylights.renderer.device import get_context
    from manylights.renderer.passes import DeviceScene
    from manylights.scene.mitsuba_xml import load_scene
    get_context()

    peak_reset = reset_peak_rss()
    base = current_rss()

    def rss():
        return peak_rss()

    stages = {}
    t0 = time.perf_counter()
    scene = load_scene(path)
    stages["parse"] = {"seconds": time.perf_counter() - t0, "rss_growth_bytes": rss() - base}
    gc.collect()
    kept0 = scene_array_bytes(scene)
    if traced:
        tracemalloc.start()

    def stage(name, fn):
        t0 = time.perf_counter()
        out = fn()
        rec = {"seconds": time.perf_counter() - t0, "rss_growth_bytes": rss() - base}
        if traced:
            gc.collect()
            current, peak = tracemalloc.get_traced_memory()
            rec.update({"peak_bytes": kept0 + peak, "kept_bytes": kept0 + current})
            tracemalloc.reset_peak()
        stages[name] = rec
        return out

    ds = stage("bvh_and_upload", lambda: DeviceScene(scene))
    stage("light_structures", lambda: ds.ensure_structures(["alias", "tree"]))
    return {"triangles": scene.num_triangles, "lights": len(scene.lights), "stages": stages,
            "scene_array_bytes": kept0, "rss_growth_bytes": rss() - base,
            "peak_reset": peak_reset}


def _spawn(path: Path, traced: bool) -> dict:
    p = subprocess.run([sys.executable, __file__, "--worker", str(path)]
                       + (["--traced"] if traced else []), capture_output=True, text=True,
                       timeout=1800)
    if p.returncode != 0:
        raise RuntimeError(f"memory worker failed on {path.name}: "
                           f"{p.stderr.strip().splitlines()[-1:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def measure(kind: str, size: int) -> dict:
    from manylights.renderer.memory import estimate_scene_bytes
    with tempfile.TemporaryDirectory(prefix="ml-mem-") as tmp:
        path = make_scene_file(kind, size, Path(tmp))
        traced = _spawn(path, True)
        untraced = _spawn(path, False)
    if not untraced["peak_reset"]:
        raise RuntimeError("cannot reset the peak resident memory (/proc/self/clear_refs): "
                           "ru_maxrss would count the imports' peak, not the scene's")
    stages = {k: dict(v, rss_growth_bytes=untraced["stages"][k]["rss_growth_bytes"],
                      seconds=untraced["stages"][k]["seconds"])
              for k, v in traced["stages"].items()}
    peak = max(v.get("peak_bytes", 0) for v in stages.values())
    model = estimate_scene_bytes(traced["triangles"], traced["lights"], ("alias", "tree"))["host"]
    return {"kind": kind, "size": size, "triangles": traced["triangles"],
            "lights": traced["lights"], "stages": stages, "traced_peak_bytes": peak,
            "scene_array_bytes": traced["scene_array_bytes"],
            "rss_growth_bytes": untraced["rss_growth_bytes"], "model_host_bytes": model}


def fit(x, y) -> tuple[float, float]:
    """Least-squares slope and intercept of y against x."""
    slope, intercept = np.polyfit(np.asarray(x, np.float64), np.asarray(y, np.float64), 1)
    return float(slope), float(intercept)


def run(quick: bool = False) -> dict:
    s = sizes(quick)
    results = [measure(kind, n) for kind in ("triangles", "lights") for n in s[kind]]
    rows = []
    for r in results:
        st = r["stages"]
        rows.append({"scene": f"{r['triangles']:,} triangles, {r['lights']:,} lights",
                     "parse RSS growth MiB": st["parse"]["rss_growth_bytes"] / MiB,
                     "scene arrays MiB": r["scene_array_bytes"] / MiB,
                     "BVH + upload peak MiB": st["bvh_and_upload"]["peak_bytes"] / MiB,
                     "light structures peak MiB": st["light_structures"]["peak_bytes"] / MiB,
                     "kept after build MiB": st["light_structures"]["kept_bytes"] / MiB,
                     "peak RSS growth MiB": r["rss_growth_bytes"] / MiB,
                     "model (memory.py) MiB": r["model_host_bytes"] / MiB,
                     "parse s": st["parse"]["seconds"],
                     "build s": st["bvh_and_upload"]["seconds"] + st["light_structures"]["seconds"]})
    fits = []
    for kind, per in (("triangles", "triangle"), ("lights", "light")):
        rs = [r for r in results if r["kind"] == kind]
        x = [r[kind] for r in rs]
        row = {"per": per, "sizes": ", ".join(f"{v:,}" for v in x)}
        for label, key in (("traced peak B", "traced_peak_bytes"),
                           ("peak RSS growth B", "rss_growth_bytes"),
                           ("model B", "model_host_bytes")):
            row[label] = fit(x, [r[key] for r in rs])[0]
        row["parse RSS growth B"] = fit(x, [r["stages"]["parse"]["rss_growth_bytes"] for r in rs])[0]
        row["parse µs"] = 1e6 * fit(x, [r["stages"]["parse"]["seconds"] for r in rs])[0]
        row["kept after build B"] = fit(x, [r["stages"]["light_structures"]["kept_bytes"]
                                           for r in rs])[0]
        fits.append(row)
    notes = ["Bytes (and parse microseconds) per triangle and per light are the slopes of "
             "least-squares lines through the sizes measured (the intercept absorbs fixed "
             "costs). 'traced peak' is the parsed scene's arrays plus tracemalloc's peak "
             "(numpy and Python objects) during the BVH build and upload and the light "
             "structures (tracemalloc starts after the parse: tracing the parser's many small "
             "objects makes it several times slower); 'peak RSS growth' is the peak resident "
             "memory (VmHWM, reset after the OpenCL start-up) less the resident memory before "
             "the parse, in a process without tracemalloc, and includes the parser's peak and "
             "PoCL's own copies of the buffers; 'model' is "
             "manylights.renderer.memory.estimate_scene_bytes (host), which refuses scenes that cannot "
             "fit.",
             "Per light includes the light's two triangles of geometry (its share of the "
             "BVH), its parse from XML, the alias table and the light tree."]
    return section("Peak host memory per triangle and per light", fits, notes,
                   tables=[{"title": "Each size (MiB above the process before the parse; seconds without tracemalloc)",
                            "rows": rows}], sizes=results, machine=machine())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--traced", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(args.worker, args.traced)))
        return 0
    res = run(args.quick)
    return print_and_save(res, args.json)


if __name__ == "__main__":
    sys.exit(main())
