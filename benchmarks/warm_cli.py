"""Wall time of a warm `manylights render scenes/cornell-36.xml --spp 1 -o OUT.exr`: the
command run once to fill the kernel caches, then timed; the median of the timed runs
against the target of 1.5 s, with where the time goes.

    python benchmarks/warm_cli.py [--quick] [--repeats 3] [--json OUT.json]

The breakdown comes from the run record the command writes (its JSON: render wall seconds,
kernel compile/fetch seconds, BVH seconds) and from two more commands timed the same way:
the interpreter starting and exiting (`python -c pass`), importing the CLI, importing
what a render imports, and that plus making the OpenCL context. What remains (parsing the
scene, writing the EXR, PNG and JSON) is the difference.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import machine, median, section, section_markdown  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "cornell-36.xml"
TARGET_SECONDS = 1.5
# What the render command imports (the CLI itself imports lazily), and the context it makes.
RENDER_IMPORTS = ("import manylights.cli, manylights.render, manylights.output, "
                  "manylights.xmlscene")
CONTEXT = "; from manylights.device import get_context; get_context()"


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
    # The breakdown's parts are differences of separate commands: their fastest runs, the
    # least disturbed by other work, differ more meaningfully than their medians.
    python, imports, render_imports, context, colour = (
        min(time_command([sys.executable, "-c", code], repeats)[1])
        for code in ("pass", "import manylights.cli", RENDER_IMPORTS, RENDER_IMPORTS + CONTEXT,
                     "import colour"))
    render_wall = float(record["wall_seconds"])
    parts = {"interpreter start and exit": python,
             "import manylights.cli": imports - python,
             "import the render path (numpy, pyopencl, OpenImageIO, ...)": render_imports - imports,
             "OpenCL platform, context and queue": context - render_imports,
             "render (passes, run record's wall)": render_wall,
             "of which kernel": float(record["kernel_seconds"]),
             "program build or cache fetch": float(record["compile_seconds"]),
             "BVH build": float(record["bvh_seconds"])}
    parts["rest (parse, outputs, ...)"] = (times[mid] - context - render_wall
                                           - parts["program build or cache fetch"]
                                           - parts["BVH build"])
    # The PNG preview's sRGB curve comes from colour-science, imported when the PNG is written.
    parts["of which: import colour-science (PNG's sRGB curve)"] = colour - python
    met = wall <= TARGET_SECONDS
    rows = [{"command": "manylights render scenes/cornell-36.xml --spp 1 -o OUT.exr",
             "median wall s": wall, "runs s": ", ".join(f"{t:.3f}" for t in times),
             "target s": TARGET_SECONDS, "met": met}]
    breakdown = [{"part": k, "seconds": v} for k, v in parts.items()]
    notes = [f"One untimed run first (kernel caches warm), then the median of {repeats}; "
             f"{' '.join(Path(c).name for c in cmd[:1])} from {Path(cmd[0]).parent}.",
             "The breakdown takes the fastest of each helper command's runs (its parts are "
             "differences between separate commands); the render's parts come from the run "
             "record of the median run; 'rest' is that run's wall time less all of them.",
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
    print(section_markdown(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
