"""The learned estimator's settings against the tree, at equal samples per pixel.

    python benchmarks/learned_settings.py [--scenes rooms-1k,rooms-10k,cornell-36,many-1000,FILE.xml]
        [--spp 32] [--seeds 2] [--reference-spp 1024] [--settings NAME:KEY=V,...;...] [-o DIR]

For each scene at its own size and each setting: relMSE at --spp (mean of --seeds seeds,
emitters hidden) against the reference that benchmarks/time_to_error.py keeps in DIR (made
there if missing: `tree`, --reference-spp, another seed), over `tree`'s relMSE with the same
seeds; and the render seconds (kernels and the learner's host time) over the tree's. A
setting is a set of the estimator's constants: `groups` (LEARNED_GROUPS, the cut's nodes
twice that), `grid` (cells along the scene's longest side at the finest level), `levels`
(LEARNED_LEVELS), `prior` (PRIOR_SAMPLES), `factor_min` (LEARNED_FACTOR_MIN), `until`
(LEARNED_UNTIL), `prime` (PRIME_STRIDE, 0: no priming pass), `moment` (MOMENT: 1, factors
from the records' mean; 2, from their second moment); the rest stay at their
defaults. Each (scene, setting) runs in a process of its own, which sets them before the
renderer is imported (they are compiled into the program). Writes DIR/learned_settings.json
and .md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

DEFAULT_SETTINGS = ";".join([
    "one level, 1/128, 32 groups:levels=1,grid=128,groups=32",
    "one level, 1/128:levels=1,grid=128",
    "one level, 1/64:levels=1,grid=64",
    "one level, 1/32:levels=1,grid=32",
    "one level, 1/16:levels=1,grid=16",
    "one level, 1/8:levels=1,grid=8",
    "two levels, 1/16 to 1/32:levels=2,grid=32",
    "defaults (three levels, 1/8 to 1/32, 256 groups):",
    "128 groups:groups=128",
    "512 groups:groups=512",
    "four levels, 1/8 to 1/64:levels=4,grid=64",
    "prior 4:prior=4",
    "prior 64:prior=64",
])


def parse_settings(text: str) -> list[tuple[str, dict]]:
    out = []
    for item in filter(None, (s.strip() for s in text.split(";"))):
        name, _, kv = item.partition(":")
        values = {}
        for pair in filter(None, kv.split(",")):
            k, _, v = pair.partition("=")
            values[k.strip()] = float(v) if k.strip() == "prior" else int(v)
        out.append((name.strip(), values))
    return out


def apply(values: dict) -> None:
    """Set the learned estimator's constants before anything else imports them."""
    import manylights.constants as C
    consts = {}
    if "groups" in values:
        consts["LEARNED_GROUPS"] = values["groups"]
        consts["LEARNED_NODES"] = 2 * values["groups"]
    if "levels" in values:
        consts["LEARNED_LEVELS"] = values["levels"]
        consts["LEARNED_CELLS"] = max(1 << 14, 1 << (11 + 3 * (values["levels"] - 1)))
    if "factor_min" in values:
        consts["LEARNED_FACTOR_MIN"] = values["factor_min"]
    if "until" in values:
        consts["LEARNED_UNTIL"] = values["until"]
    for k, v in consts.items():
        setattr(C, k, v)
        C.TABLE.constants[k] = dataclasses.replace(C.TABLE.constants[k], value=v)
    import manylights.lights.learned as L
    if "prior" in values:
        L.PRIOR_SAMPLES = values["prior"]
    if "grid" in values:
        L.GRID_RESOLUTION = values["grid"]
    if "prime" in values:
        L.PRIME_STRIDE = values["prime"]
    if "moment" in values:
        L.MOMENT = values["moment"]


def child(scene_name: str, estimator: str, values: dict, spp: int, seeds: int, ref_path: str,
          reference_spp: int) -> dict:
    apply(values)
    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from time_to_error import reference

    from manylights.analysis.metrics import relmse
    from manylights.renderer.loop import render
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.passes import DeviceScene
    from manylights.scene.mitsuba_xml import load_scene
    scene = load_scene(scene_name)
    scene.hide_emitters = True
    ref, _ = reference(scene, Path(ref_path), "tree", reference_spp, DeviceScene(scene))
    opts = RenderOptions(estimator)
    r = DeviceScene(scene).renderer(opts)
    render(scene, opts, spp=1, seed=999, renderer=r)         # warm-up: not counted
    errs, secs, cast, blocked = [], [], 0, 0
    for s in range(seeds):
        res = render(scene, opts, spp=spp, seed=s, renderer=r)
        m = res.metadata
        errs.append(relmse(res.mean, ref))
        secs.append(m["kernel_seconds"] + m.get("learned_update_seconds", 0.0)
                    + m.get("learned_count_seconds", 0.0))
        cast += m.get("shadow_rays", 0)
        blocked += m.get("shadow_rays_blocked", 0)
    return {"relmse": float(np.mean(errs)), "seconds": float(np.mean(secs)),
            "visible_share": 1 - blocked / cast if cast else None,
            "learned_cells": res.metadata.get("learned_trained_cells"),
            "learned_bytes": res.metadata.get("learned_bytes"),
            "learned_host_bytes": res.metadata.get("learned_host_bytes")}


def run_child(args, path: Path, estimator: str, values: dict) -> dict:
    ref = Path(args.output) / f"ref-{path.stem}-{args.reference_spp}.npz"
    cmd = [sys.executable, __file__, "--child", json.dumps(
        {"scene": str(path), "estimator": estimator, "values": values, "spp": args.spp,
         "seeds": args.seeds, "ref": str(ref), "reference_spp": args.reference_spp})]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="rooms-1k,rooms-10k,cornell-36,many-1000")
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--reference-spp", type=int, default=1024)
    ap.add_argument("--settings", default=DEFAULT_SETTINGS)
    ap.add_argument("-o", "--output", default="out/time_to_error")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        c = json.loads(args.child)
        print(json.dumps(child(c["scene"], c["estimator"], c["values"], c["spp"], c["seeds"],
                               c["ref"], c["reference_spp"])))
        return 0
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_common import machine, markdown_table
    Path(args.output).mkdir(parents=True, exist_ok=True)
    settings = parse_settings(args.settings)
    scenes = [Path(s) if s.endswith(".xml") else ROOT / "scenes" / f"{s}.xml"
              for s in args.scenes.split(",")]
    result = {"machine": machine(), "spp": args.spp, "seeds": args.seeds,
              "command": "python benchmarks/learned_settings.py " + " ".join(
                  a for a in (argv or sys.argv[1:]) if not a.startswith("--settings")),
              "tree": {}, "settings": {}}
    for path in scenes:
        result["tree"][path.stem] = t = run_child(args, path, "tree", {})
        print(f"{path.stem}: tree relMSE {t['relmse']:.5f}, {t['seconds']:.3f} s",
              file=sys.stderr, flush=True)
        for name, values in settings:
            r = run_child(args, path, "learned", values)
            result["settings"].setdefault(name, {"values": values, "scenes": {}})
            result["settings"][name]["scenes"][path.stem] = r
            print(f"  {name}: relMSE {r['relmse']:.5f} ({r['relmse'] / t['relmse']:.2f}x), "
                  f"{r['seconds']:.3f} s", file=sys.stderr, flush=True)
    rows = [{"setting": "`tree` relMSE (s)", **{
        p.stem: f"{result['tree'][p.stem]['relmse']:.4g} ({result['tree'][p.stem]['seconds']:.2f})"
        for p in scenes}}]
    for name, s in result["settings"].items():
        rows.append({"setting": name, **{
            p.stem: f"{r['relmse'] / result['tree'][p.stem]['relmse']:.2f}x "
                    f"({r['seconds'] / result['tree'][p.stem]['seconds']:.2f}x)"
            for p in scenes for r in [s["scenes"][p.stem]]}})
    md = [f"# learned against tree at {args.spp} spp: relMSE (render seconds)", "",
          f"`{result['command']}`", "", markdown_table(rows), ""]
    out = Path(args.output)
    (out / "learned_settings.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "learned_settings.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
