"""The `manylights` command line: a thin layer over the library API."""

from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path

from manylights.version import __version__
from manylights.arguments import add_render_options, parse_defines, render_options
from manylights.errors import ManylightsError

EXIT_USAGE = 2


EXIT_INTERRUPTED = 130   # 128 + SIGINT: stopped by Ctrl-C, what was rendered written
EXIT_TERMINATED = 143    # 128 + SIGTERM: the same, after SIGTERM
EXIT_STATUSES = ("exit status: 0 finished; 2 bad input (a one-line error, nothing written); "
                 "130 after Ctrl-C and 143 after SIGTERM: the render stopped after its current "
                 "pass and wrote what it had, marked partial (a second Ctrl-C aborts, 130, "
                 "writing nothing)")


class StopFlag:
    """The first Ctrl-C (or SIGTERM) asks the render to stop after the current pass and write
    what it has; a second Ctrl-C aborts at once. `signum` is the first signal received."""

    def __init__(self):
        self.signum = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def __call__(self) -> bool:
        return self.requested

    def _handle(self, signum, frame):
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        if self.signum is None:
            self.signum = signum
        print("\nmanylights: stopping after this pass (Ctrl-C again to abort)", file=sys.stderr)

    def install(self):
        signal.signal(signal.SIGINT, self._handle)
        signal.signal(signal.SIGTERM, self._handle)

    def exit_status(self) -> int:
        """0, or the status that says which signal stopped the render (128 + its number)."""
        return {None: 0, signal.SIGINT: EXIT_INTERRUPTED,
                signal.SIGTERM: EXIT_TERMINATED}.get(self.signum, 128 + int(self.signum or 0))


def cmd_render(args) -> int:
    from manylights import api
    from manylights.renderer.output import write_json

    if args.spp is not None and args.spp < 1:
        raise ManylightsError(f"--spp must be at least 1 (got {args.spp})")
    if args.pass_size is not None and args.pass_size < 1:
        raise ManylightsError(f"--pass-size must be at least 1 (got {args.pass_size})")
    if not math.isfinite(args.exposure):
        raise ManylightsError(f"--exposure must be a finite number of stops (got {args.exposure})")
    scene = api.load(args.scene, **parse_defines(args.define))
    out = Path(args.output or args.resume or Path(args.scene).with_suffix(".exr").name)
    png = Path(args.png) if args.png else out.with_suffix(".png")
    js = Path(args.json) if args.json else out.with_suffix(".json")
    if out.suffix.lower() != ".exr":
        raise ManylightsError(f"{out}: the output must be an .exr file")
    for p in (out, png, js):
        if not (p.parent if str(p.parent) else Path(".")).is_dir():
            raise ManylightsError(f"{p}: output folder '{p.parent}' does not exist")
    options = render_options(args)
    if args.regions and args.adaptive is not None:
        raise ManylightsError("give --regions or --adaptive, not both")
    if args.cluster and (args.regions or args.adaptive is not None):
        raise ManylightsError("--cluster renders plain renders only (not --regions or --adaptive)")
    if args.time_budget is not None and args.adaptive is None:
        raise ManylightsError("--time-budget is for --adaptive (a plan sets budget_seconds)")
    if args.png_overlay and not (args.regions or args.adaptive is not None):
        raise ManylightsError("--png-overlay draws region borders: it needs --regions or --adaptive")
    resume = {}
    if args.resume:
        if args.regions or args.adaptive is not None:
            raise ManylightsError("--resume continues plain renders only (not --regions or --adaptive)")
        acc, record = _load_resume(args, options, scene)
        resume = dict(accumulator=acc, start_sample=record["next_sample"])
    if args.seed is None:
        args.seed = 0
    plan = None
    if args.regions:
        from manylights.selective.plan_file import load_plan
        plan = load_plan(args.regions)   # checked before the first pass
    stop = StopFlag()
    stop.install()
    result = api.render(scene, options, args.spp, args.seed,
                        regions=plan, adaptive=args.adaptive, pilot_spp=args.pilot_spp,
                        time_budget=args.time_budget,
                        device=args.device, progress=not args.quiet,
                        pass_size=args.pass_size, cluster=args.cluster, should_stop=stop,
                        **resume)
    meta = result.record
    if result.region is not None:
        result.write(out)
    else:
        _write_exr_resumable(out, result.raw, args, options)
    if not args.no_png:
        result.write(png, args.exposure, overlay=args.png_overlay)
    write_json(js, dict(meta, output=str(out), png=None if args.no_png else str(png)))
    if not args.quiet:
        state = "PARTIAL " if result.partial else ""
        spp = (f"{len(meta['regions'])} regions, {meta['mean_spp']:.1f} spp mean "
               f"({meta['spp']} max)" if result.region is not None else f"{meta['spp']} spp")
        print(f"{state}{out}: {spp}, {meta['estimator']}, "
              f"{meta['seconds']:.2f} s ({meta['kernel_seconds']:.2f} s kernel), "
              f"{meta['samples_per_second'] / 1e6:.2f} M samples/s, "
              f"{meta['shadow_rays_per_second'] / 1e6:.2f} M shadow rays/s, "
              f"{meta['nonfinite_samples']} non-finite samples", file=sys.stderr)
    return stop.exit_status()


def _scene_identity(args) -> str:
    import hashlib
    import json
    h = hashlib.sha256(Path(args.scene).read_bytes())
    h.update(json.dumps(parse_defines(args.define), sort_keys=True).encode())
    return h.hexdigest()


def _load_resume(args, options, scene):
    """(Accumulator, record) of the partial render args.resume, checked against this run;
    sets args.seed and args.spp from it where they are not given."""
    from manylights.renderer.output import RESUME_ATTRIBUTE, read_accumulators, read_exr
    src = Path(args.resume)
    if not src.is_file():
        raise ManylightsError(f"{src}: no such file to resume")
    _, meta = read_exr(src)
    if int(meta.get("manylights:partial", 0)) != 1:
        raise ManylightsError(f"{src}: not a partial render, nothing to resume")
    name = meta.get(RESUME_ATTRIBUTE)
    if not name or not (src.parent / name).is_file():
        raise ManylightsError(f"{src}: its resume accumulators ({name or 'not named'}) are missing")
    acc, record = read_accumulators(src.parent / name)
    if record.get("scene_sha256") != _scene_identity(args):
        raise ManylightsError(f"{src}: was rendered from a different scene file or -D values "
                              f"({record.get('scene')})")
    if record.get("options") != options.as_dict():
        diff = sorted(k for k, v in options.as_dict().items() if record["options"].get(k) != v)
        raise ManylightsError(f"{src}: was rendered with other options ({', '.join(diff)})")
    if args.seed is None:
        args.seed = record["seed"]
    elif args.seed != record["seed"]:
        raise ManylightsError(f"{src}: was rendered with --seed {record['seed']}, not {args.seed}")
    if (record.get("width"), record.get("height")) != (scene.sensor.width, scene.sensor.height) \
            or acc.num_pixels != scene.sensor.width * scene.sensor.height:
        raise ManylightsError(f"{src}: its film size differs from the scene's")
    if args.spp is None:
        args.spp = record["spp_requested"]
    if args.spp <= record["next_sample"]:
        raise ManylightsError(f"{src}: already has {record['next_sample']} spp; --spp must be more")
    return acc, record


def _write_exr_resumable(out: Path, result, args, options) -> None:
    """The EXR; for a partial render first the float64 accumulators beside it (sidecar .npz,
    named in the EXR), so that `--resume` can continue it bit for bit."""
    from manylights.renderer.output import RESUME_ATTRIBUTE, resume_path, write_accumulators, write_exr
    side = resume_path(out)
    meta = result.metadata
    if result.partial and getattr(result, "accumulator", None) is not None:
        write_accumulators(side, result.accumulator, {
            "scene": str(args.scene), "scene_sha256": _scene_identity(args),
            "options": options.as_dict(), "seed": meta["seed"], "next_sample": meta["spp"],
            "spp_requested": meta["spp_requested"], "width": meta["width"],
            "height": meta["height"]})
        write_exr(out, result, metadata={RESUME_ATTRIBUTE: side.name})
    else:
        write_exr(out, result)
        if side.exists():   # the accumulators of the partial render this one finished
            side.unlink()


def cmd_devices(args) -> int:
    from manylights.renderer.device import describe, list_devices, select_device
    default = select_device(None)
    for p, d in list_devices():
        mark = "*" if (p.int_ptr, d.int_ptr) == (default[0].int_ptr, default[1].int_ptr) else " "
        print(f"{mark} {describe(p, d)}  ({d.version.strip()}, {d.max_compute_units} compute units)")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse, with usage errors on one line like every other error."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from manylights.lights.registry import REGISTRY
    ap = _Parser(prog="manylights", epilog=EXIT_STATUSES, description=(
        "A many-light renderer: which light gets the shadow ray, and what each answer costs."))
    ap.add_argument("--version", action="version", version=f"manylights {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("render", help="render a scene file to EXR, PNG and a JSON record",
                       epilog=EXIT_STATUSES)
    r.add_argument("scene", help="scene file (Mitsuba 3 XML subset)")
    r.add_argument("--estimator", default="uniform", choices=sorted(REGISTRY),
                   help="direct-light estimator (default: uniform)")
    add_render_options(r)
    r.add_argument("--spp", type=int, default=None, help="samples per pixel (default: the scene's)")
    r.add_argument("--seed", type=int, default=None, help="random seed (default: 0)")
    r.add_argument("--resume", metavar="OUT.exr",
                   help="continue the partial render OUT.exr (written by an interrupted render) "
                        "to --spp (default: its requested spp); same scene, options and seed")
    r.add_argument("-o", "--output", help="output EXR (default: SCENE_NAME.exr here)")
    r.add_argument("--png", help="PNG preview (default: the output with .png)")
    r.add_argument("--no-png", action="store_true", help="write no PNG preview")
    r.add_argument("--json", help="JSON run record (default: the output with .json)")
    r.add_argument("--exposure", type=float, default=0.0, help="PNG exposure in stops")
    r.add_argument("--device", help="OpenCL device whose 'platform: name' contains this")
    r.add_argument("--cluster", metavar="local[:N]|tcp://HOST:PORT",
                   help="render the passes on a Dask cluster: N local worker processes "
                        "(default 2) or a running scheduler")
    r.add_argument("--pass-size", type=int, default=None, help="samples per pixel per pass")
    r.add_argument("-D", "--define", action="append", metavar="NAME=VALUE",
                   help="set a scene parameter ($NAME), as Mitsuba's -D")
    r.add_argument("--regions", metavar="PLAN.toml",
                   help="selective rendering: a plan of regions, each with its own estimator, "
                        "options and spp (these flags are their defaults)")
    r.add_argument("--adaptive", type=float, metavar="TARGET",
                   help="adaptive sampling: after a pilot, more samples (up to --spp) only where "
                        "the estimated relative error is above TARGET")
    r.add_argument("--time-budget", type=float, metavar="SECONDS",
                   help="--adaptive: render for this many seconds (start-up apart), up to --spp "
                        "if given, by the measured seconds per sample")
    r.add_argument("--pilot-spp", type=int, default=8,
                   help="--adaptive: samples per pixel of the pilot (default: 8)")
    r.add_argument("--png-overlay", action="store_true",
                   help="draw region borders on the PNG preview")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    r.set_defaults(func=cmd_render)

    d = sub.add_parser("devices", help="list OpenCL devices (* marks the default)")
    d.set_defaults(func=cmd_devices)

    from manylights.view.command import add_arguments as add_view_arguments, cmd_view
    v = sub.add_parser("view", help="watch a render converge in the browser: estimators, "
                                    "camera and painted regions chosen live")
    add_view_arguments(v)
    v.set_defaults(func=cmd_view)

    from manylights.scene.generate import add_command as add_generate
    add_generate(sub)
    from manylights.analysis.commands import add_commands
    add_commands(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except ManylightsError as e:
        print(f"manylights: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("manylights: aborted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
