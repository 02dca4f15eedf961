"""`manylights view SCENE`: the command line of the viewer (its flags and what they start)."""

from __future__ import annotations

from manylights.arguments import add_render_options, parse_defines, render_options
from manylights.errors import ManylightsError


def add_arguments(p) -> None:
    from manylights.lights.registry import REGISTRY
    p.add_argument("scene", help="scene file (Mitsuba 3 XML subset)")
    p.add_argument("--port", type=int, default=0,
                   help="port to listen on (default: 0, a free one; the URL says which)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default: 127.0.0.1, this machine only)")
    p.add_argument("--estimator", default="uniform", choices=sorted(REGISTRY),
                   help="the estimator to start with (default: uniform)")
    add_render_options(p)
    p.add_argument("--spp", type=int, default=None,
                   help="samples per pixel to render up to (default: the scene's)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--reference", metavar="REF.exr",
                   help="an image of the same scene to plot relMSE against")
    p.add_argument("--out", metavar="DIR",
                   help="folder for exported plans and images (default: the scene's)")
    p.add_argument("--device", help="OpenCL device whose 'platform: name' contains this")
    p.add_argument("-D", "--define", action="append", metavar="NAME=VALUE",
                   help="set a scene parameter ($NAME), as Mitsuba's -D")
    p.add_argument("--open", action="store_true", help="open the page in a web browser")


def cmd_view(args) -> int:
    try:
        from manylights.view.server import serve
    except ImportError as e:
        raise ManylightsError(f"the viewer needs aiohttp ({e}): pip install 'manylights[view]'") \
            from None
    from manylights.view.session import Session
    if not 0 <= args.port <= 65535:
        raise ManylightsError(f"--port must be in 0..65535 (got {args.port})")
    session = Session(args.scene, options=render_options(args), spp=args.spp, seed=args.seed,
                      reference=args.reference, out_dir=args.out, device=args.device,
                      defines=parse_defines(args.define))
    return serve(session, args.host, args.port, open_browser=args.open)
