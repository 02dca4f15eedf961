"""Command-line arguments that more than one command shares: the render options' flags and
-D scene parameters. Both `manylights.cli` and the analysis commands build on this module,
so that the library never imports the command line."""

from __future__ import annotations

from manylights.errors import ManylightsError


def parse_defines(items) -> dict[str, str]:
    """-D NAME=VALUE flags as a dict, for the scene's $NAME parameters."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise ManylightsError(f"-D expects name=value (got '{it}')")
        k, v = it.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def add_render_options(p) -> None:
    """The flags of RenderOptions, shared by every command that renders."""
    p.add_argument("--integrator", choices=("direct", "path"), default=None,
                   help="integrator (default: the scene's)")
    p.add_argument("--max-depth", type=int, default=None,
                   help="path: longest path in segments, -1 unbounded (Mitsuba's convention)")
    p.add_argument("--mis", choices=("on", "off"), default="on",
                   help="weight light and BSDF samples by MIS (default: on)")
    p.add_argument("--shadow-rays", type=int, default=1,
                   help="next-event estimates per vertex (default: 1)")
    p.add_argument("--candidates", type=int, default=8, help="ris: candidates (default: 8)")
    p.add_argument("--ris-source", choices=("power", "tree"), default="power",
                   help="ris: where candidates come from (default: power)")


def render_options(args, estimator: str | None = None):
    """The RenderOptions the flags of add_render_options ask for (estimator: --estimator's)."""
    from manylights.renderer.options import RenderOptions
    return RenderOptions(estimator=estimator or args.estimator, integrator=args.integrator,
                         max_depth=args.max_depth, mis=args.mis == "on",
                         shadow_rays=args.shadow_rays, candidates=args.candidates,
                         ris_source=args.ris_source).validate()
