"""The analysis subcommands of `manylights` (variance, compare), each a thin layer over
manylights.analysis: parse, check, call the library, write the files."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from manylights.arguments import add_render_options, parse_defines, render_options
from manylights.errors import ManylightsError

DEFAULT_SPP_BUDGETS = "1,2,4,8,16"
DEFAULT_TIME_BUDGETS = "0.25,0.5,1,2"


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


def _options_text(opts) -> str:
    d = opts.as_dict()
    d.pop("estimator", None)
    return ", ".join(f"{k}={'scene' if v is None else v}" for k, v in d.items())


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

def cmd_variance(args) -> int:
    from manylights.renderer.output import exr_metadata, write_json
    from manylights.scene.mitsuba_xml import load_scene

    from . import plots, variance
    from .images import write_channels_exr, write_png8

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
    for name, key in (("variance", "variance"), ("relvar", "relvar"), ("across", "across"),
                      ("ratio", "ratio")):
        if key in study:
            for i, c in enumerate("RGB"):
                channels[f"{name}.{c}"] = study[key][..., i]
    exr_meta = exr_metadata(meta)
    exr_meta.update({"manylights:runs": args.runs,
                     "manylights:seeds": ",".join(map(str, study["seeds"]))})
    files = {"exr": out / "variance.exr", "variance_png": out / "variance.png",
             "relvar_png": out / "relvar.png", "json": out / "variance.json"}
    write_channels_exr(files["exr"], channels, exr_meta)

    scales = {}
    pngs = [("variance_png", "variance", "variance of the pixel mean"),
            ("relvar_png", "relvar", "relative variance var/(mean^2+0.01)")]
    if "ratio" in study:
        files["ratio_png"] = out / "ratio.png"
        pngs.append(("ratio_png", "ratio", f"across-runs / estimated variance ({args.runs} runs)"))
    for key, arr, title in pngs:
        values = variance.channel_mean(study[arr])
        lo, hi = (0.1, 10.0) if arr == "ratio" else plots.auto_range(values)
        scales[arr] = {"lo": lo, "hi": hi, "log": True, "shows": "mean of R, G, B"}
        write_png8(files[key], plots.false_colour(values, lo, hi, log=True, title=title),
                   {"manylights:shows": f"{arr}, mean of R, G, B, log scale {lo:g} .. {hi:g}"})

    summ = study["summary"]
    record = {k: meta[k] for k in ("scene", "estimator", "integrator", "mis", "options",
                                   "device", "width", "height", "num_lights", "version",
                                   "host", "defines", "pass_size")}
    record.update({"spp": args.spp, "runs": args.runs, "seeds": study["seeds"],
                   "kernel_seconds": study["kernel_seconds"],
                   "wall_seconds": study["wall_seconds"],
                   "nonfinite_samples": study["nonfinite_samples"], "eps": 1e-2,
                   "summary": summ, "png_scales": scales,
                   "files": {k: str(v) for k, v in files.items()},
                   "ratio_definition": "across-runs variance (ddof=1) / mean over runs of each "
                                       "render's sum/sum-of-squares variance of the mean"})
    write_json(files["json"], record)
    if study["nonfinite_samples"]:
        _warn(f"{study['nonfinite_samples']} non-finite samples were left out (a bug)")
    line = (f"{out}: {meta['estimator']}, {args.spp} spp x {args.runs} run(s), "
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
    from manylights.lights import registry as est
    from manylights.renderer.output import to_srgb8, write_json
    from manylights.scene.mitsuba_xml import load_scene

    from . import compare, plots, raster, report
    from .images import write_csv, write_png8, write_text

    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    if not names:
        raise ManylightsError("--estimators: no estimators given")
    for n in names:
        est.get(n)
    names = list(dict.fromkeys(names))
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
    base = _options(args, names[0])
    scene = load_scene(args.scene, parse_defines(args.define))
    width, height = scene.sensor.width, scene.sensor.height
    crop = _parse_crop(args.crop, width, height)
    seeds = compare.assign_seeds(names, budgets, args.seed)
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
    if not args.reference:
        ref_spp = args.reference_spp
        if ref_spp is None:
            ref_spp = 64 if args.time else max(64, 4 * int(max(budgets)))
        _say(args, f"reference: estimator all, {ref_spp} spp, seed {ref_seed}")
        reference = compare.render_reference(scene, ref_spp, ref_seed, base, args.device,
                                             args.pass_size)

    def progress(row):
        _say(args, f"{row['estimator']:>16} {plots.format_number(float(row['budget'])):>6} "
                   f"{row['budget_kind']}: {row['spp']:>6} spp, relMSE {row['relmse']:.4g}, "
                   f"{row['wall_seconds']:.3f} s wall, {row['kernel_seconds']:.3f} s kernel")

    images = {}
    renderers = {}
    rows = compare.run_comparison(scene, names, budgets, reference, options=base,
                                  time_budget=args.time, seed=args.seed, device=args.device,
                                  pass_size=args.pass_size, images=images, on_row=progress,
                                  renderers=renderers)
    summary = compare.summarise(rows, args.target)
    min_relmse = min(r["relmse"] for r in rows)
    if reference.estimated_relmse is not None and reference.estimated_relmse > min_relmse / 10:
        warnings.append(f"the reference is too noisy: its estimated relMSE "
                        f"{reference.estimated_relmse:.3g} exceeds 1/10 of the smallest relMSE "
                        f"measured ({min_relmse:.3g}); render it with more samples")
    spiky = [r for r in rows if r["relmse_top_share"] >= 0.5]
    if spiky:
        k = max(1, math.ceil(compare.TOP_FRACTION * width * height))
        warnings.append(f"in {len(spiky)} of {len(rows)} renders half or more of the relMSE "
                        f"comes from the worst 0.1 % of pixels ({k}): rare bright paths (such "
                        f"as camera rays grazing small emitters), or pixels where the reference "
                        f"missed them, decide those numbers; expect noisy curves")
    bad = sum(r["nonfinite_samples"] for r in rows)
    if bad:
        warnings.append(f"{bad} non-finite samples were left out of the renders (a bug)")
    for w in warnings:
        _warn(w)

    files, skipped = [], []
    kind = "wall seconds"
    curves = [(n, [r["wall_seconds"] for r in rows if r["estimator"] == n],
               [r["relmse"] for r in rows if r["estimator"] == n]) for n in names]
    plot = plots.loglog_plot(curves, kind, "relMSE",
                             title=f"relMSE against wall time: {Path(args.scene).name}",
                             hline=(args.target, f"target {plots.format_number(args.target)}"))
    write_png8(out / "error_vs_time.png", plot)
    files.append("error_vs_time.png")

    t_equal, pick = compare.equal_time_rows(rows)
    chosen = [images[(n, pick[n]["budget"])] for n in names]
    if crop is None:
        size = min(width, height, max(16, min(width, height) // 3))
        crop = compare.crop_window(chosen, reference.image, size)
    x, y, cw, ch = crop
    factor = max(1, min(8, math.ceil(160 / max(ch, 1))))
    panels = []
    for n, im in zip(names, chosen):
        r = pick[n]
        panels.append((raster.upscale(to_srgb8(im[y:y + ch, x:x + cw], args.exposure), factor),
                       [n, f"{r['spp']} spp, {r['wall_seconds']:.3g} s",
                        f"relMSE {r['relmse']:.3g}"]))
    ref_label = (f"all, {reference.spp} spp" if reference.source == "rendered"
                 else Path(reference.path).name)
    panels.append((raster.upscale(to_srgb8(reference.image[y:y + ch, x:x + cw],
                                                 args.exposure), factor),
                   ["reference", ref_label,
                    "est. relMSE " + (f"{reference.estimated_relmse:.3g}"
                                      if reference.estimated_relmse is not None else "?")]))
    write_png8(out / "crops.png", plots.montage(panels))
    files.append("crops.png")

    first = next(iter(renderers.values()))
    seeds_by_est = {n: [seeds[(n, b)] for b in budgets] for n in names}
    record = {
        "scene": str(args.scene), "width": width, "height": height,
        "num_lights": len(scene.lights), "device": str(first.device_info),
        "machine": report.machine(), "options": base.as_dict(),
        "options_text": _options_text(base), "budget_kind": "seconds" if args.time else "spp",
        "budgets": budgets, "target": args.target, "seed": args.seed, "seeds": seeds_by_est,
        "seeds_text": (f"renders {args.seed}..{args.seed + len(seeds) - 1} (estimator-major, "
                       f"budgets ascending)" + (f", reference {reference.seed}"
                                                if reference.source == "rendered" else "")),
        "reference": reference.as_dict(), "rows": rows, "summary": summary,
        "warnings": warnings, "skipped": skipped,
        "crops": {"x": x, "y": y, "w": cw, "h": ch, "time": t_equal,
                  "renders": {n: {"budget": pick[n]["budget"], "seed": pick[n]["seed"]}
                              for n in names}},
        "metrics": report.METRIC_TEXT, "eps": 1e-2,
        "files": files + ["results.json", "results.csv", "report.md"],
    }
    from manylights import __version__
    record["version"] = __version__
    write_csv(out / "results.csv", rows, report.CSV_COLUMNS)
    write_text(out / "report.md", report.report_markdown(record))
    write_json(out / "results.json", record)
    if not args.quiet:
        print(report.ranked_table_markdown(summary))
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
                    "of R independent renders and its ratio to the estimate. Writes "
                    "variance.exr, variance.png, relvar.png, ratio.png (with runs) and "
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
        description="Render each estimator at growing budgets (spp, or wall seconds with "
                    "--time), measure relMSE, MSE and MARE against a reference, and write "
                    "results.json, results.csv, error_vs_time.png, crops.png and report.md "
                    "into the output folder.")
    c.add_argument("scene", help="scene file (Mitsuba 3 XML subset)")
    c.add_argument("--estimators", required=True, help="comma-separated estimator names "
                   f"(from {', '.join(sorted(REGISTRY))})")
    c.add_argument("--reference", help="reference EXR with R, G, B channels of the scene's size")
    c.add_argument("--reference-spp", type=int, default=None,
                   help="render the reference with the 'all' estimator at this spp (default "
                        "when no --reference: 4x the largest spp budget, at least 64)")
    c.add_argument("--budgets", default=None,
                   help=f"comma-separated budgets: spp (default {DEFAULT_SPP_BUDGETS}), or "
                        f"seconds with --time (default {DEFAULT_TIME_BUDGETS})")
    c.add_argument("--time", action="store_true",
                   help="budgets are wall seconds: render passes until each is spent")
    c.add_argument("--target", type=float, default=0.01,
                   help="relMSE whose time to reach is reported (default: 0.01)")
    c.add_argument("--seed", type=int, default=0,
                   help="first seed; every render has its own (default: 0)")
    c.add_argument("--crop", default=None, metavar="X,Y,W,H",
                   help="crops.png region (default: the window with the largest error)")
    c.add_argument("--exposure", type=float, default=0.0, help="crops exposure in stops")
    c.add_argument("-o", "--output", required=True, help="output folder (created if missing)")
    _add_render_flags(c)
    c.set_defaults(func=cmd_compare)

    from .stability import add_command as add_stability
    add_stability(subparsers)
