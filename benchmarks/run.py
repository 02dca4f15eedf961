"""Every benchmark in one command: ray throughput against Embree, compile time, host memory,
the warm CLI, and the sections other modules provide (estimators' cost against N, the
10^6-light memory target, render speed and equal-time quality against Mitsuba 3 and
Cycles). Writes DIR/results.json and DIR/results.md.

    python benchmarks/run.py [--quick] [--only SECTION,...] [--no-embree] -o DIR

Each figure is a median over repeats; each comparison is a ratio taken in the same run.
A section is a module of benchmarks/ with `run(quick: bool) -> dict` (see bench_common.py
for the dict; a `run` that takes `out_dir` gets DIR/SECTION for files of its own); a module
with only `main(argv)` is called with `-o DIR/SECTION` (and `--quick`, which it must
accept to run in a quick run), its printed output and the markdown it writes kept. A section whose module is
missing, whose peer is not installed, or that fails is named in the report with the reason;
the others still run.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import inspect
import io
import json
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_common import machine, section_markdown  # noqa: E402

# Section name -> module in benchmarks/, in the order they run.
SECTIONS = {
    "ray_throughput": "ray_throughput",
    "compile_time": "compile_time",
    "host_memory": "host_memory",
    "warm_cli": "warm_cli",
    "estimators": "estimators",
    "light_memory": "light_memory",
    "peers_render": "peers_render",
}


def _import(module: str):
    if not (HERE / f"{module}.py").exists():
        return None, f"benchmarks/{module}.py is not present"
    try:
        return importlib.import_module(module), None
    except Exception as e:
        return None, f"benchmarks/{module}.py does not import ({type(e).__name__}: {e})"


def _call_main(mod, name: str, quick: bool, out_dir: Path) -> dict:
    """A module with only main(argv): run it into its own folder, keep what it printed and
    the markdown it wrote."""
    sub = out_dir / name
    sub.mkdir(parents=True, exist_ok=True)
    argv = ["-o", str(sub)] + (["--quick"] if quick else [])
    buf, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
            rc = mod.main(argv)
    except SystemExit as e:   # argparse refusing the arguments
        rc = e.code
    printed = buf.getvalue()
    if rc == 2 and "unrecognized arguments: --quick" in err.getvalue():
        # Its full run is not a quick one: name it rather than run it for minutes.
        return {"title": name.replace("_", " "), "rows": [], "notes": [],
                "status": "not available",
                "unavailable": [f"{name}: benchmarks/{SECTIONS[name]}.py has no run(quick) and "
                                "its main() takes no --quick; run it alone, or without --quick"]}
    notes = [f"run through its main({' '.join(argv)}); exit status {rc}"]
    markdown = [p.read_text() for p in sorted(sub.glob("*.md"))]
    result = {"title": name.replace("_", " "), "rows": [], "notes": notes, "unavailable": [],
              "stdout": printed, "markdown": markdown}
    if rc not in (0, None):
        result["unavailable"].append(f"{name}: main() exited with status {rc}: "
                                     f"{printed.strip().splitlines()[-1:] or ''}")
    return result


def run_section(name: str, quick: bool, out_dir: Path, options: dict) -> dict:
    t0 = time.perf_counter()
    result = _run_section(name, quick, out_dir, options)
    result.setdefault("status", "ok")
    result["seconds"] = time.perf_counter() - t0
    return result


def _run_section(name: str, quick: bool, out_dir: Path, options: dict) -> dict:
    mod, why = _import(SECTIONS[name])
    if mod is None:
        return {"title": name.replace("_", " "), "rows": [], "notes": [],
                "unavailable": [f"{name}: not available ({why})"], "status": "not available"}
    try:
        if hasattr(mod, "run"):
            kwargs = dict(options.get(name, {}))
            if "out_dir" in inspect.signature(mod.run).parameters:   # files of its own
                kwargs["out_dir"] = out_dir / name
            result = mod.run(quick, **kwargs)
        elif hasattr(mod, "main"):
            result = _call_main(mod, name, quick, out_dir)
        else:
            return {"title": name, "rows": [], "notes": [], "status": "not available",
                    "unavailable": [f"{name}: benchmarks/{SECTIONS[name]}.py has neither "
                                    "run(quick) nor main(argv)"]}
    except Exception as e:
        result = {"title": name.replace("_", " "), "rows": [], "notes": [], "status": "failed",
                  "unavailable": [f"{name}: failed ({type(e).__name__}: {e})"],
                  "traceback": traceback.format_exc()}
    return result


def write_results(out_dir: Path, results: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, text in (("results.json", json.dumps(results, indent=2, default=str) + "\n"),
                       ("results.md", markdown(results))):
        tmp = out_dir / (name + ".tmp")
        tmp.write_text(text)
        tmp.replace(out_dir / name)


def markdown(results: dict) -> str:
    m = results["machine"]
    out = ["# manylights benchmarks", "",
           f"{m['host']}, {m['cpus']} CPUs ({m['machine']}), Python {m['python']}; "
           f"{'quick' if results['quick'] else 'full'} run started {m['when']}, "
           f"load average at start {m['load_average']}, at end {results['load_average_end']}. "
           "Figures are medians over repeats; ratios are taken in the same run.", ""]
    for name, sec in results["sections"].items():
        out.append(section_markdown(sec))
        for md in sec.get("markdown", []):
            out += [md.strip(), ""]
        out.append(f"_{name}: {sec.get('status', 'ok')}, {sec.get('seconds', 0):.1f} s_\n")
    missing = [u for sec in results["sections"].values() for u in sec.get("unavailable", [])]
    if missing:
        out += ["## Not run", ""] + [f"- {u}" for u in missing] + [""]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes and few repeats")
    ap.add_argument("--only", help=f"comma-separated sections ({', '.join(SECTIONS)})")
    ap.add_argument("--ray-scenes", default="cornell-36,mesh-100k",
                    help="scenes of the ray-throughput section")
    ap.add_argument("--no-embree", action="store_true", help="ray throughput without Embree")
    ap.add_argument("--no-one-thread", action="store_true",
                    help="ray throughput without the run with PoCL held to one thread")
    ap.add_argument("-o", "--output", required=True, help="folder for results.json and .md")
    args = ap.parse_args(argv)
    names = list(SECTIONS) if not args.only else [s.strip() for s in args.only.split(",")]
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        print(f"run.py: unknown section(s) {', '.join(unknown)} (have {', '.join(SECTIONS)})",
              file=sys.stderr)
        return 2
    out_dir = Path(args.output)
    options = {"ray_throughput": {"scenes": tuple(args.ray_scenes.split(",")),
                                  "use_embree": not args.no_embree,
                                  "one_thread": not args.no_one_thread}}
    results = {"machine": machine(), "quick": args.quick, "sections": {}}
    for name in names:
        print(f"[{name}] ...", file=sys.stderr, flush=True)
        results["sections"][name] = sec = run_section(name, args.quick, out_dir, options)
        print(f"[{name}] {sec.get('status')} in {sec['seconds']:.1f} s", file=sys.stderr)
        for u in sec.get("unavailable", []):
            print(f"  not run: {u}", file=sys.stderr)
        results["load_average_end"] = machine()["load_average"]
        write_results(out_dir, results)   # after every section: a crash loses nothing
    print(f"wrote {out_dir / 'results.json'} and {out_dir / 'results.md'}")
    failed = [n for n, s in results["sections"].items() if s.get("status") == "failed"]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
