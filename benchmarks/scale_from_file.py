"""Scene files of 10^4 to 10^6 lights: how long one takes to load and how much memory, and
the whole-process peak of a small `tree` render of it (targets at 10^6: load <= 60 s and
<= 4 GB; the render <= 1 GB).

    python benchmarks/scale_from_file.py [--quick] [--sizes 10000,100000,1000000] [--json OUT.json]

For each size N, in a temporary folder:

    manylights generate -n N --layout ceiling --total-light-area 2.5 --lights-as-mesh \\
        --width 64 --height 64 --spp 1 -o DIR/scene.xml

writes the scene: N triangle lights in 16 binary PLY meshes (one per level of radiance)
under a ceiling, over a floor with three boxes. Then, each in a fresh process:
- load: manylights.scene.mitsuba_xml.load_scene alone, its seconds and the process's peak
  resident memory (ru_maxrss: Python and numpy's imports included, no OpenCL);
- render: `manylights render DIR/scene.xml --estimator tree --spp 1 --no-png --quiet -o
  DIR/out.exr`, three times, its wall seconds and whole-process peak (ru_maxrss of the
  child, from wait4): the figure the 1 GB target is about;
- stages: the same render through the API, stage by stage, in one process: the peak
  resident memory (VmHWM, reset before each stage) above the resident memory when the
  stage began, and what the stage left resident: the parse, DeviceScene (the BVH build and
  the upload), ensure_structures(("tree",)) (the light tree's build and upload) and one
  pass. That says which part of the render's peak is which.
At the smallest size (if at most 10^4) the same lights are also loaded from the XML-element
form (one `<shape type="rectangle">` a light, `manylights generate` without
--lights-as-mesh), for the per-light cost the mesh form removes.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import machine, median, print_and_save, section  # noqa: E402

MiB = float(1 << 20)
GB = 1e9
LOAD_SECONDS_TARGET = 60.0
LOAD_BYTES_TARGET = 4 * GB
RENDER_BYTES_TARGET = 1 * GB
COMMAND = "python benchmarks/scale_from_file.py"
GENERATE = ["--layout", "ceiling", "--total-light-area", "2.5", "--width", "64",
            "--height", "64", "--spp", "1"]
STAGES = ("parse", "device_scene", "tree", "render")
XML_BASELINE_MAX = 10_000   # the XML-element form's load, at the smallest size up to this
RENDER_REPEATS = 3          # the render's peak moves by about 10 % from run to run (malloc)


def sizes(quick: bool) -> list[int]:
    return [10_000, 100_000] if quick else [10_000, 100_000, 1_000_000]


def _manylights(*args: str) -> list[str]:
    return [sys.executable, "-m", "manylights", *args]


def _peak_of(cmd: list[str]) -> dict:
    """Run cmd through os.wait4: its wall seconds and its own peak resident bytes."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        p = subprocess.Popen(cmd, stdout=out, stderr=err, text=True)
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[-8:])} failed ({p.returncode}): "
                           f"{stderr.strip().splitlines()[-1:]}")
    return {"seconds": wall, "peak_rss_bytes": usage.ru_maxrss * 1024, "stdout": stdout}


# ----------------------------------------------------------------------- worker processes

def _status_bytes(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f"no {field} in /proc/self/status")


def _reset_peak() -> None:
    """Reset VmHWM to the current resident memory (Linux >= 4.0)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def _load_worker(path: str) -> dict:
    from manylights.scene.mitsuba_xml import load_scene
    t0 = time.perf_counter()
    scene = load_scene(path)
    return {"seconds": time.perf_counter() - t0, "lights": len(scene.lights),
            "triangles": scene.num_triangles}


def _stages_worker(path: str) -> dict:
    from manylights.renderer.device import get_context
    from manylights.renderer.loop import render
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.passes import DeviceScene, Renderer
    from manylights.scene.mitsuba_xml import load_scene

    get_context()
    out = {"before": _status_bytes("VmRSS"), "stages": {}}
    held = {}

    def stage(name, fn):
        before = _status_bytes("VmRSS")
        _reset_peak()
        t0 = time.perf_counter()
        held[name] = fn()
        out["stages"][name] = {"seconds": time.perf_counter() - t0,
                               "peak_above_start": _status_bytes("VmHWM") - before,
                               "kept": _status_bytes("VmRSS") - before}

    stage("parse", lambda: load_scene(path))
    scene = held["parse"]
    stage("device_scene", lambda: DeviceScene(scene))
    ds = held["device_scene"]
    stage("tree", lambda: ds.ensure_structures(("tree",)))
    stage("render", lambda: render(scene, RenderOptions("tree"), spp=1, seed=0,
                                   renderer=Renderer(scene, RenderOptions("tree"),
                                                     device_scene=ds)))
    return out


def _worker(kind: str, path: str) -> dict:
    return {"load": _load_worker, "stages": _stages_worker}[kind](path)


def _spawn(kind: str, path: Path) -> dict:
    got = _peak_of([sys.executable, __file__, "--worker", kind, str(path)])
    rec = json.loads(got["stdout"].strip().splitlines()[-1])
    rec["process_peak_rss_bytes"] = got["peak_rss_bytes"]
    return rec


# ----------------------------------------------------------------------- the benchmark

def measure(n: int, folder: Path, xml_baseline: bool) -> dict:
    scene = folder / f"lights-{n}.xml"
    gen = _peak_of(_manylights("generate", "-n", str(n), *GENERATE, "--lights-as-mesh",
                               "-o", str(scene)))
    file_bytes = sum(p.stat().st_size for p in folder.glob(f"lights-{n}.*"))
    load = _spawn("load", scene)
    renders = [_peak_of(_manylights("render", str(scene), "--estimator", "tree", "--spp", "1",
                                    "--no-png", "--quiet", "-o", str(folder / f"out-{n}.exr")))
               for _ in range(RENDER_REPEATS)]
    stages = _spawn("stages", scene)
    rec = {"lights": n, "file_bytes": file_bytes, "generate_seconds": gen["seconds"],
           "load": load, "render": {"seconds": [r["seconds"] for r in renders],
                                    "peak_rss_bytes": [r["peak_rss_bytes"] for r in renders]},
           "stages": stages}
    if xml_baseline:
        xml = folder / f"elements-{n}.xml"
        _peak_of(_manylights("generate", "-n", str(n), *GENERATE, "-o", str(xml)))
        rec["xml_elements_load"] = _spawn("load", xml)
    for p in folder.iterdir():
        p.unlink()
    return rec


def rows_of(results: list[dict]) -> tuple[list[dict], list[dict]]:
    main, parts = [], []
    for r in results:
        n = r["lights"]
        peaks = r["render"]["peak_rss_bytes"]
        main.append({"lights": n, "files MB": r["file_bytes"] / 1e6,
                     "generate s": r["generate_seconds"],
                     "load s": r["load"]["seconds"],
                     "load peak RSS MiB": r["load"]["process_peak_rss_bytes"] / MiB,
                     "render s (median)": median(r["render"]["seconds"]),
                     "render peak RSS MiB (min–max)": "–".join(
                         f"{v / MiB:.0f}" for v in (min(peaks), max(peaks))),
                     "render peak GB (max)": max(peaks) / GB})
        st = r["stages"]["stages"]
        row = {"lights": n, "before (Python, OpenCL) MiB": r["stages"]["before"] / MiB}
        for s in STAGES:
            row[f"{s} peak / kept MiB"] = (f"{st[s]['peak_above_start'] / MiB:.0f} / "
                                           f"{st[s]['kept'] / MiB:.0f}")
        row["process peak MiB"] = r["stages"]["process_peak_rss_bytes"] / MiB
        parts.append(row)
    return main, parts


def run(quick: bool = False, sizes_: list[int] | None = None) -> dict:
    ns = sizes_ or sizes(quick)
    results = []
    with tempfile.TemporaryDirectory(prefix="ml-scale-") as tmp:
        for i, n in enumerate(ns):
            results.append(measure(n, Path(tmp), xml_baseline=i == 0 and n <= XML_BASELINE_MAX))
    main, parts = rows_of(results)
    top = results[-1]
    notes = [f"command: `{COMMAND}`; scenes from `manylights generate -n N "
             f"{' '.join(GENERATE)} --lights-as-mesh` (N triangle lights in 16 PLY meshes)",
             "load: load_scene alone in a fresh process, peak RSS of the whole process "
             "(imports included); render: `manylights render SCENE --estimator tree --spp 1` "
             f"on 64x64, {RENDER_REPEATS} runs, the median wall seconds and the whole "
             "process's peak RSS (it varies from run to run with where malloc places the "
             "builds' temporaries; the target is checked against the largest)",
             "stages (second table): the same render through the API in one process; each "
             "stage's peak RSS above the resident memory when it began, and what it left "
             "resident (after the parse the scene's arrays stay held through the render)"]
    base = results[0].get("xml_elements_load")
    if base is not None:
        n0 = results[0]["lights"]
        notes.append(f"the same {n0:,} lights as XML elements (one <shape type='rectangle'> "
                     f"each): load {base['seconds']:.2f} s, peak RSS "
                     f"{base['process_peak_rss_bytes'] / MiB:.0f} MiB; as meshes "
                     f"{results[0]['load']['seconds']:.2f} s")
    n = top["lights"]
    load_s, load_b = top["load"]["seconds"], top["load"]["process_peak_rss_bytes"]
    peak = max(top["render"]["peak_rss_bytes"])
    met = {"load_seconds": load_s <= LOAD_SECONDS_TARGET,
           "load_bytes": load_b <= LOAD_BYTES_TARGET, "render_bytes": peak <= RENDER_BYTES_TARGET}
    notes.append(f"at {n:,} lights: load {load_s:.1f} s (target <= {LOAD_SECONDS_TARGET:g} s: "
                 f"{'met' if met['load_seconds'] else 'NOT met'}), load peak "
                 f"{load_b / GB:.3f} GB (<= 4 GB: {'met' if met['load_bytes'] else 'NOT met'}), "
                 f"render peak {peak / GB:.3f} GB at most (<= 1 GB: "
                 f"{'met' if met['render_bytes'] else 'NOT met'})"
                 + ("" if n == 1_000_000 else "; measured below 10^6 lights"))
    return section(f"Scene files of {ns[0]:,} to {n:,} lights ({COMMAND})", main, notes,
                   tables=[{"title": "Where the render's memory goes (MiB; peak above the "
                                     "stage's start / kept after it)", "rows": parts}],
                   sizes=results, targets_met=met, machine=machine())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="10^4 and 10^5 lights")
    ap.add_argument("--sizes", default=None, help="comma-separated light counts")
    ap.add_argument("--json")
    ap.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(_worker(*args.worker)))
        return 0
    ns = [int(s) for s in args.sizes.split(",")] if args.sizes else None
    res = run(args.quick, ns)
    print_and_save(res, args.json)
    return 0 if all(res["targets_met"].values()) or res["sizes"][-1]["lights"] < 10 ** 6 else 1


if __name__ == "__main__":
    sys.exit(main())
