"""Wall time of a warm `manylights render scenes/cornell-36.xml --spp 1 -o OUT.exr`: the
command run once to fill the kernel caches, then timed; the median of the timed runs
against the target of 1.5 s, with where the time goes.

    python benchmarks/warm_cli.py [--quick] [--repeats 3] [--json OUT.json]

The breakdown comes from the run record the command writes (its JSON: render wall seconds,
kernel compile/fetch seconds, BVH seconds), from the interpreter starting and exiting
(`python -c pass`), and from one more render under `python -X importtime` (what it spends
importing, by top-level module). What remains (parsing the scene, the OpenCL context,
writing the EXR, PNG and JSON) is the difference.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import machine, median, section, print_and_save  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "cornell-36.xml"
TARGET_SECONDS = 1.5
# One record of python -X importtime: "import time: self | cumulative | <indent>name".
IMPORT_RECORD = re.compile(r"import time:\s+\d+ \|\s+(\d+) \| ( *)([A-Za-z_][\w.]*)")


def cli_command() -> list[str]:
    """The `manylights` console script of this interpreter's environment, else
    `python -m manylights`."""
    script = Path(sys.executable).parent / "manylights"
    if script.exists():
        return [str(script)]
    found = shutil.which("manylights")
    return [found] if found else [sys.executable, "-m", "manylights"]


def time_command(cmd: list[str], repeats: int, warmup: int = 1) -> tuple[float, list[float]]:
    """(median wall seconds, every timed run's seconds) of `cmd`, after `warmup` runs."""
    times = []
    for i in range(warmup + repeats):
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
        dt = time.perf_counter() - t0
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): "
                               f"{p.stderr.strip().splitlines()[-1:]}")
        if i >= warmup:
            times.append(dt)
    return median(times), times


def import_times(render_args: list[str]) -> dict[str, float]:
    """Seconds each top-level import took in one render process (python -X importtime)."""
    with tempfile.TemporaryDirectory(prefix="ml-cli-") as tmp:
        args = list(render_args)
        args[-1] = str(Path(tmp) / "importtime.exr")   # the -o value
        p = subprocess.run([sys.executable, "-X", "importtime", "-m", "manylights"] + args,
                           capture_output=True, text=True, cwd=ROOT, timeout=300)
    if p.returncode != 0:
        raise RuntimeError(f"render under -X importtime failed ({p.returncode})")
    out = {}
    # Warnings printed during an import can share its line: match records, not lines.
    for m in IMPORT_RECORD.finditer(p.stderr):
        cumulative, indent, name = int(m.group(1)), m.group(2), m.group(3)
        if indent == "":   # a top-level import (nested ones are inside its cumulative time)
            out[name] = out.get(name, 0.0) + cumulative * 1e-6
    return out


def run(quick: bool = False, repeats: int = 3) -> dict:
    with tempfile.TemporaryDirectory(prefix="ml-cli-") as tmp:
        base = cli_command() + ["render", str(SCENE), "--spp", "1", "-o"]
        outs = [Path(tmp) / f"cornell-36-{i}.exr" for i in range(repeats + 1)]
        times = [time_command(base + [str(o)], 1, warmup=0)[0] for o in outs]
        records = [json.loads(o.with_suffix(".json").read_text()) for o in outs]
    times, records = times[1:], records[1:]        # the first run fills the caches
    order = sorted(range(repeats), key=times.__getitem__)
    mid = order[(repeats - 1) // 2]                # the median run (the lower one if even)
    wall, record = median(times), records[mid]
    cmd = base
    # The breakdown: the run record of the median run (render, program, BVH); the fastest of
    # a few `python -c pass` (interpreter start and exit); and, from one more run under
    # `python -X importtime`, what the render's process spent importing, by top-level module.
    python = min(time_command([sys.executable, "-c", "pass"], repeats)[1])
    imports = import_times(base[len(cli_command()):] + ["OUT.exr"])
    # render()'s wall time includes making the Renderer: the BVH, the upload, the program.
    render_wall = float(record["wall_seconds"])
    program, bvh = float(record["compile_seconds"]), float(record["bvh_seconds"])
    parts = {"interpreter start and exit": python,
             "imports (all, -X importtime)": sum(imports.values()),
             "render() (run record's wall)": render_wall,
             "of which program build or cache fetch": program,
             "of which BVH build": bvh,
             "of which kernel": float(record["kernel_seconds"])}
    parts["rest (parse, context, outputs)"] = (
        times[mid] - python - parts["imports (all, -X importtime)"] - render_wall)
    top = sorted(imports.items(), key=lambda kv: -kv[1])[:6]
    met = wall <= TARGET_SECONDS
    rows = [{"command": "manylights render scenes/cornell-36.xml --spp 1 -o OUT.exr",
             "median wall s": wall, "runs s": ", ".join(f"{t:.3f}" for t in times),
             "target s": TARGET_SECONDS, "met": met}]
    breakdown = [{"part": k, "seconds": v} for k, v in parts.items()]
    breakdown += [{"part": f"import {name}", "seconds": v} for name, v in top]
    notes = [f"One untimed run first (kernel caches warm), then the median of {repeats}; "
             f"{' '.join(Path(c).name for c in cmd[:1])} from {Path(cmd[0]).parent}.",
             "Breakdown: the render's parts from the median run's record; imports from one "
             "more run under python -X importtime (top-level modules, cumulative; the largest "
             "listed), interpreter start from the fastest `python -c pass`; 'rest' is the "
             "median run's wall time less all of them (under load the parts, from separate "
             "runs, move by tens of percent).",
             f"device: {record.get('device')}"]
    return section("Warm CLI (second render of cornell-36 at 1 spp)", rows, notes,
                   tables=[{"title": "Where the time goes (seconds)", "rows": breakdown}],
                   record=record, target_met=met, machine=machine())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="(the same: three runs are cheap)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    res = run(args.quick, args.repeats)
    return print_and_save(res, args.json)


if __name__ == "__main__":
    sys.exit(main())
