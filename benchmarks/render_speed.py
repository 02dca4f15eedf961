"""Samples per second on cornell-36 (direct integrator, `uniform`), ours beside Mitsuba 3's,
measured in the same run and reported as a ratio.

    python benchmarks/render_speed.py [--spp 64] [--repeats 3] [--json OUT.json]

Mitsuba runs in a subprocess (a crashing JIT must not take the benchmark down): `llvm_ad_rgb`
when Dr.Jit finds a working libLLVM (Debian 12's 14/15 crash; `apt-get install libllvm19`
works, found through DRJIT_LIBLLVM_PATH), else `scalar_rgb`. The report says which ran.
Each figure is the median over repeats of a warm render (program built, JIT compiled).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "cornell-36.xml"

MITSUBA_SCRIPT = r"""
import json, sys, time
import mitsuba as mi
variant, scene_path, spp, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
mi.set_variant(variant)
scene = mi.load_file(scene_path)
import numpy as np
np.array(mi.render(scene, spp=spp, seed=0))  # warm-up: JIT compilation
times = []
for i in range(repeats):
    t = time.perf_counter()
    img = np.array(mi.render(scene, spp=spp, seed=i + 1))
    times.append(time.perf_counter() - t)
print(json.dumps({"times": times, "mean": float(img.mean())}))
"""


def find_libllvm() -> str | None:
    """A libLLVM new enough for Dr.Jit (>= 16), if the machine has one."""
    found = []
    for p in glob.glob("/usr/lib/*/libLLVM*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*"):
        name = os.path.basename(p)
        digits = "".join(c if c.isdigit() else " " for c in name).split()
        if digits and int(digits[0]) >= 16:
            found.append((int(digits[0]), p))
    return max(found)[1] if found else None


def run_mitsuba(spp: int, repeats: int) -> dict:
    attempts = []
    llvm = find_libllvm()
    if llvm:
        attempts.append(("llvm_ad_rgb", dict(os.environ, DRJIT_LIBLLVM_PATH=llvm)))
    attempts.append(("llvm_ad_rgb", dict(os.environ)))
    attempts.append(("scalar_rgb", dict(os.environ)))
    notes = []
    for variant, env in attempts:
        try:
            out = subprocess.run([sys.executable, "-c", MITSUBA_SCRIPT, variant, str(SCENE),
                                  str(spp), str(repeats)], env=env, capture_output=True,
                                 text=True, timeout=600)
        except subprocess.TimeoutExpired:
            notes.append(f"{variant}: timed out")
            continue
        if out.returncode == 0:
            res = json.loads(out.stdout.strip().splitlines()[-1])
            res["variant"] = variant
            res["libllvm"] = env.get("DRJIT_LIBLLVM_PATH")
            res["notes"] = notes
            return res
        notes.append(f"{variant} (libLLVM {env.get('DRJIT_LIBLLVM_PATH', 'default')}): "
                     f"exit {out.returncode}")
    return {"variant": None, "notes": notes}


def run_ours(spp: int, repeats: int) -> dict:
    from manylights.renderer.passes import Renderer
    from manylights.renderer.loop import render
    from manylights.scene.mitsuba_xml import load_scene
    scene = load_scene(SCENE)
    r = Renderer(scene, "uniform")
    render(scene, spp=1, renderer=r)  # warm-up: machine code for this local size
    runs = [render(scene, spp=spp, seed=i + 1, renderer=r).metadata for i in range(repeats)]
    return {"times": [m["wall_seconds"] for m in runs],
            "kernel_times": [m["kernel_seconds"] for m in runs],
            "shadow_rays": runs[-1]["shadow_rays"], "device": runs[-1]["device"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    samples = 256 * 256 * args.spp

    ours = run_ours(args.spp, args.repeats)
    mitsuba = run_mitsuba(args.spp, args.repeats)

    t_ours = statistics.median(ours["times"])
    t_kernel = statistics.median(ours["kernel_times"])
    result = {
        "scene": str(SCENE.relative_to(ROOT)), "spp": args.spp, "repeats": args.repeats,
        "machine": f"{platform.node()} ({os.cpu_count()} cores)", "device": ours["device"],
        "ours_samples_per_second": samples / t_ours,
        "ours_kernel_samples_per_second": samples / t_kernel,
        "ours_shadow_rays_per_second": ours["shadow_rays"] / t_ours,
        "mitsuba_variant": mitsuba["variant"], "mitsuba_notes": mitsuba["notes"],
        "when": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    print(f"cornell-36, direct, uniform, {args.spp} spp, median of {args.repeats} warm renders")
    print(f"  manylights ({ours['device']}): {result['ours_samples_per_second'] / 1e6:.2f} M samples/s "
          f"wall, {result['ours_kernel_samples_per_second'] / 1e6:.2f} M samples/s kernel, "
          f"{result['ours_shadow_rays_per_second'] / 1e6:.2f} M shadow rays/s")
    if mitsuba["variant"]:
        t_mi = statistics.median(mitsuba["times"])
        result["mitsuba_samples_per_second"] = samples / t_mi
        result["ratio_ours_to_mitsuba"] = t_mi / t_ours
        print(f"  Mitsuba 3 {mitsuba['variant']}: {samples / t_mi / 1e6:.2f} M samples/s "
              f"(one emitter and one BSDF sample per sample, MIS)")
        print(f"  ratio ours / Mitsuba: {result['ratio_ours_to_mitsuba']:.3f}")
    for n in mitsuba["notes"]:
        print(f"  note: {n}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
