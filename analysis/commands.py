"""The analysis subcommands of `manylights` (variance, compare), each a thin layer over
manylights.analysis: parse, check, call the library, write the files."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from manylights.arguments import add_render_options, parse_defines, render_options
from manylights.errors import ManylightsError

DEFAULT_SPP_BUDGETS = "1,2,4,8,16"
DEFAULT_TIME_BUDGETS = "0.25,0.5,1,2"
DEFAULT_RUNS = 4  # analysis.compare.DEFAULT_RUNS, not imported: the parser stays light


# ----------------------------------------------------------------------------- shared flags

def _add_render_flags(p) -> None:
    """The render options of `manylights render`, and the flags every analysis run shares."""
    add_render_options(p)
    p.add_argument("-D", "--define", action="append", metavar="NAME=VALUE",
                   help="set a scene parameter ($NAME), as Mitsuba's -D")
    p.add_argument("--device", help="OpenCL device whose 'platform: name' contains this")
    p.add_argument("--pass-size", type=int, default=None, help="samples per pixel per pass")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or summary lines")


def _options(args, estimator: str):
    if args.pass_size is not None and args.pass_size < 1:
        raise ManylightsError(f"--pass-size must be at least 1 (got {args.pass_size})")
    return render_options(args, estimator)


def _out_dir(path) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ManylightsError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _say(args, text: str) -> None:
    if not args.quiet:
        print(text, file=sys.stderr)


def _warn(text: str) -> None:
    print(f"manylights: warning: {text}", file=sys.stderr)


# ---------------------------------------------------------------------------------- variance

VARIANCE_MAPS = (("variance", "variance of the pixel mean"),
                 ("relvar", "relative variance var / (mean^2 + 0.01)"),
                 ("ratio", "across-runs / estimated variance"))


def cmd_variance(args) -> int:
    from manylights.renderer.output import exr_metadata, write_json
    from manylights.scene.mitsuba_xml import load_scene

    from . import plots, variance
    from .images import write_channels_exr

    if args.spp < 2:
        raise ManylightsError(f"--spp must be at least 2 for a variance (got {args.spp})")
    if args.runs < 1:
        raise ManylightsError(f"--runs must be at least 1 (got {args.runs})")
    opts = _options(args, args.estimator)
    scene = load_scene(args.scene, parse_defines(args.define))
    out = _out_dir(args.output)
    study = variance.render_variance_study(scene, opts, args.spp, args.runs, args.seed,
                                           args.device, args.pass_size)
    first = study["first"]
    meta = first.metadata
    channels = {}
    for i, c in enumerate("RGB"):
        channels[c] = study["mean"][..., i]
    for name in ("variance", "relvar", "across", "ratio"):
        if name in study:
            for i, c in enumerate("RGB"):
                channels[f"{name}.{c}"] = study[name][..., i]
    exr_meta = exr_metadata(meta)
    exr_meta.update({"manylights:runs": args.runs,
                     "manylights:seeds": ",".join(map(str, study["seeds"]))})
    write_channels_exr(out / "variance.exr", channels, exr_meta)
    files = {"exr": "variance.exr"}

    scales = {}
    for arr, title in VARIANCE_MAPS:
        if arr not in study:
            continue
        values = variance.channel_mean(study[arr])
        lo, hi = (0.1, 10.0) if arr == "ratio" else plots.auto_range(values)
        scales[arr] = {"lo": lo, "hi": hi, "log": True, "shows": "mean of R, G, B"}
        if arr == "ratio":
            title += f" ({args.runs} runs)"
        fig = plots.maps([(f"{meta['estimator']}, {args.spp} spp", values)], lo, hi, True,
                         title, f"{arr}, mean of R, G, B")
        for name in plots.save(fig, out / arr, metadata={
                "manylights:shows": f"{arr}, mean of R, G, B, log scale {lo:g} .. {hi:g}"}):
            files[name.replace(".", "_")] = name

    summ = study["summary"]
    record = {k: meta[k] for k in ("scene", "estimator", "integrator", "mis", "options",
                                   "device", "width", "height", "num_lights", "version",
                                   "host", "defines", "pass_size")}
    record.update({"spp": args.spp, "runs": args.runs, "seeds": study["seeds"],
                   "setup_seconds": study["setup_seconds"],
                   "compile_seconds": study["compile_seconds"],
                   "warmup_seconds": study["warmup_seconds"],
                   "kernel_seconds": study["kernel_seconds"],
                   "wall_seconds": study["wall_seconds"],
                   "run_wall_seconds": study["run_wall_seconds"],
                   "run_kernel_seconds": study["run_kernel_seconds"],
                   "timing": "warm: the program is built and a 1-spp render run before the "
                             "timed runs; set-up and warm-up seconds are apart",
                   "nonfinite_samples": study["nonfinite_samples"], "eps": 1e-2,
                   "summary": summ, "png_scales": scales, "files": files,
                   "ratio_definition": "across-runs variance (ddof=1) / mean over runs of each "
                                       "render's sum/sum-of-squares variance of the mean"})
    files["json"] = "variance.json"
    write_json(out / "variance.json", record)
    if study["nonfinite_samples"]:
        _warn(f"{study['nonfinite_samples']} non-finite samples were left out (a bug)")
    line = (f"{out}: {meta['estimator']}, {args.spp} spp x {args.runs} run(s), "
            f"{study['wall_seconds'] / args.runs:.3g} s wall per run (warm; set-up "
            f"{study['setup_seconds']:.3g} s, warm-up {study['warmup_seconds']:.3g} s), "
            f"mean relative variance {summ['relvar']['mean']:.4g} (expected relMSE)")
    if summ.get("ratio_mean") is not None:
        ok = "within" if summ["ratio_within_bound"] else "OUTSIDE"
        line += (f"; across/estimated variance: mean {summ['ratio_mean']:.4f}, {ok} "
                 f"1 +- {summ['ratio_bound']:.4f}")
    _say(args, line)
    if summ.get("ratio_within_bound") is False:
        _warn(f"the variance estimate disagrees with the across-runs variance: mean ratio "
              f"{summ['ratio_mean']:.4f} is outside 1 +- {summ['ratio_bound']:.4f}")
    return 0


# ----------------------------------------------------------------------------------- compare

def _parse_budgets(text: str, time_budget: bool) -> list:
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        try:
            v = float(item)
        except ValueError:
            raise ManylightsError(f"--budgets: '{item}' is not a number") from None
        if not (math.isfinite(v) and v > 0):
            raise ManylightsError(f"--budgets: '{item}' must be positive")
        if not time_budget:
            if not v.is_integer():
                raise ManylightsError(f"--budgets: '{item}' is not a whole number of samples "
                                      f"(use --time for seconds)")
            v = int(v)
        out.append(v)
    if not out:
        raise ManylightsError("--budgets: no budgets given")
    return sorted(set(out))


def _parse_crop(text, width, height):
    if text is None:
        return None
    try:
        x, y, w, h = (int(v) for v in text.split(","))
    except ValueError:
        raise ManylightsError(f"--crop expects X,Y,W,H in pixels (got '{text}')") from None
    if not (w > 0 and h > 0 and 0 <= x and 0 <= y and x + w <= width and y + h <= height):
        raise ManylightsError(f"--crop {text} does not fit in the {width}x{height} image")
    return x, y, w, h


def cmd_compare(args) -> int:
    from manylights.renderer.passes import DeviceScene
    from manylights.scene.mitsuba_xml import load_scene

    from . import compare, compare_files, report, summary
    from .plots import format_number
    from .variants import parse_variants

    budgets = _parse_budgets(args.budgets or (DEFAULT_TIME_BUDGETS if args.time
                                              else DEFAULT_SPP_BUDGETS), args.time)
    if not (args.target > 0 and math.isfinite(args.target)):
        raise ManylightsError(f"--target must be a positive relMSE (got {args.target})")
    if args.reference and args.reference_spp is not None:
        raise ManylightsError("give --reference or --reference-spp, not both")
    if args.reference_spp is not None and args.reference_spp < 1:
        raise ManylightsError(f"--reference-spp must be at least 1 (got {args.reference_spp})")
    if args.seed < 0:
        raise ManylightsError(f"--seed must be at least 0 (got {args.seed})")
    if not 1 <= args.runs <= 1000:
        raise ManylightsError(f"--runs must be in 1..1000 (got {args.runs})")
    base = _options(args, "uniform")
    variants = parse_variants(args.estimators, base)
    scene = load_scene(args.scene, parse_defines(args.define))
    width, height = scene.sensor.width, scene.sensor.height
    crop = _parse_crop(args.crop, width, height)
    labels = [v.label for v in variants]
    seeds = compare.assign_seeds(labels, budgets, args.runs, args.seed)
    ref_seed = args.seed + len(seeds)
    if ref_seed >= compare.SEED_LIMIT:
        raise ManylightsError("--seed is too large: every render's seed must fit in 32 bits")
    warnings = []
    if args.reference:
        reference = compare.load_reference(args.reference, width, height)
        if reference.seed is not None and reference.seed in seeds.values():
            warnings.append(f"the reference's seed {reference.seed} is also a render's seed; "
                            f"renders of the same options would share its random numbers "
                            f"(choose --seed so they differ)")
    out = _out_dir(args.output)
    t0 = time.perf_counter()
    ds = DeviceScene(scene, args.device)
    scene_setup = time.perf_counter() - t0
    if not args.reference:
        ref_spp = args.reference_spp
        if ref_spp is None:
            ref_spp = 64 if args.time else max(64, 4 * int(max(budgets)))
        _say(args, f"reference: estimator all, {ref_spp} spp, seed {ref_seed}")
        reference = compare.render_reference(scene, ref_spp, ref_seed, base, args.device,
                                             args.pass_size,
                                             renderer=ds.renderer(base.with_(estimator="all")))

    def progress(row):
        _say(args, f"{row['estimator']:>16} {format_number(float(row['budget'])):>6} "
                   f"{row['budget_kind']} run {row['run']}: {row['spp']:>6} spp, relMSE "
                   f"{row['relmse']:.4g}, {row['wall_seconds']:.3f} s wall, "
                   f"{row['kernel_seconds']:.3f} s kernel")

    _say(args, f"building and warming {len(variants)} program(s); then {args.runs} run(s) of "
               f"{len(budgets)} budget(s) each")
    comp = compare.run_comparison(scene, variants, budgets, reference, runs=args.runs,
                                  options=base, time_budget=args.time, seed=args.seed,
                                  pass_size=args.pass_size, exposure=args.exposure,
                                  on_row=progress, device_scene=ds)
    comp.scene_setup_seconds = scene_setup
    tabs = summary.tables(comp, args.target)
    warnings += compare_files.warnings_for(comp, reference, width, height)
    for w in warnings:
        _warn(w)
    record = compare_files.make_record(comp, tabs, reference, scene_path=args.scene,
                                       scene=scene, options=base, target=args.target,
                                       seed=args.seed, warnings=warnings)
    record = compare_files.write_comparison(out, comp, tabs, reference, record,
                                            scene_name=Path(args.scene).name,
                                            exposure=args.exposure, crop=crop)
    if not args.quiet:
        print(report.ranked_table_markdown(record))
        print(f"wrote {out}/: {', '.join(record['files'])}", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------------- parser

def add_commands(subparsers) -> None:
    """Add the analysis subcommands to the `manylights` parser."""
    from manylights.lights.registry import REGISTRY

    v = subparsers.add_parser(
        "variance", help="variance maps: per-pixel variance of the mean, across-runs variance",
        description="Per-pixel variance of the pixel mean (from one render's sum and sum of "
                    "squares), relative variance, and with --runs R the across-runs variance "
                    "of R independent renders and its ratio to the estimate. The program is "
                    "built and warmed before the timed runs. Writes variance.exr, "
                    "variance.png/.pdf, relvar.png/.pdf, ratio.png/.pdf (with runs) and "
                    "variance.json into the output folder.")
    v.add_argument("scene", help="scene file (Mitsuba 3 XML subset)")
    v.add_argument("--estimator", default="uniform", choices=sorted(REGISTRY),
                   help="direct-light estimator (default: uniform)")
    v.add_argument("--spp", type=int, required=True, help="samples per pixel of each render")
    v.add_argument("--runs", type=int, default=1,
                   help="independent renders (seeds S, S+1, ...); 2 or more adds the "
                        "across-runs variance and the ratio check (default: 1)")
    v.add_argument("--seed", type=int, default=0, help="first seed (default: 0)")
    v.add_argument("-o", "--output", required=True, help="output folder (created if missing)")
    _add_render_flags(v)
    v.set_defaults(func=cmd_variance)

    c = subparsers.add_parser(
        "compare", help="error against run time of several estimators, against a reference",
        description="Build and warm each estimator's program, then render it R times (--runs, "
                    "independent seeds) at growing budgets (spp, or wall seconds with --time), "
                    "measure relMSE, MSE, MARE and FLIP against a reference, and write "
                    "results.json, results.csv, points.csv, report.md, report.html and the "
                    "figures (PNG and PDF) into the output folder.")
    c.add_argument("scene", help="scene file (Mitsuba 3 XML subset)")
    c.add_argument("--estimators", required=True,
                   help="comma-separated variants, each an estimator name (from "
                        f"{', '.join(sorted(REGISTRY))}) with optional ':key=value' changes "
                        "(candidates, source, shadow_rays, integrator, max_depth, rr_depth, "
                        "mis), e.g. 'tree,ris:candidates=4,ris:candidates=16:source=tree'; "
                        "each is a curve and a row, named as written")
    c.add_argument("--reference", help="reference EXR with R, G, B channels of the scene's size")
    c.add_argument("--reference-spp", type=int, default=None,
                   help="render the reference with the 'all' estimator at this spp (default "
                        "when no --reference: 4x the largest spp budget, at least 64)")
    c.add_argument("--budgets", default=None,
                   help=f"comma-separated budgets: spp (default {DEFAULT_SPP_BUDGETS}), or "
                        f"seconds with --time (default {DEFAULT_TIME_BUDGETS})")
    c.add_argument("--time", action="store_true",
                   help="budgets are wall seconds: render passes until each is spent")
    c.add_argument("--runs", type=int, default=DEFAULT_RUNS,
                   help="independent renders per budget, for the 95 %% intervals "
                        f"(default: {DEFAULT_RUNS})")
    c.add_argument("--target", type=float, default=0.01,
                   help="relMSE whose time to reach is reported (default: 0.01)")
    c.add_argument("--seed", type=int, default=0,
                   help="first seed; every render has its own (default: 0)")
    c.add_argument("--crop", default=None, metavar="X,Y,W,H",
                   help="crops region (default: the window with the largest error)")
    c.add_argument("--exposure", type=float, default=0.0,
                   help="crops' and FLIP's exposure in stops")
    c.add_argument("-o", "--output", required=True, help="output folder (created if missing)")
    _add_render_flags(c)
    c.set_defaults(func=cmd_compare)

    from .stability import add_command as add_stability
    add_stability(subparsers)
