"""Stability study (DESIGN.md, "Stiff and extreme cases"): generated extreme scenes, each
rendered with every estimator of the registry; for each, the non-finite sample count (must be
0), the bias against `all` (a whole-image Z-score from the variance channels), relMSE at equal
samples against the `all` render, and the time. `manylights stability [-o DIR] [--quick]`.

Scenes are built through the API: a base scene (camera, floor, optionally a box) parsed from
a tiny XML string, and the lights (parallelograms, each with its two emitter triangles, as the
parser makes them) appended as arrays, so 10^5 lights cost no XML.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from manylights.scene.model import LIGHT_PARALLELOGRAM, Lights, Material, Scene

REFERENCE = "all"
ALPHA = 0.01
SEED_REFERENCE = 1
SEED_ESTIMATOR = 2


# --- scenes ---------------------------------------------------------------------------------

def base_scene(width: int, height: int, spp: int, scale: float = 1.0,
               offset=(0.0, 0.0, 0.0), box: bool = True) -> Scene:
    """A floor ([-4, 4]^2 at y = 0, normal +y) seen from above and in front, all scaled by
    `scale` and moved by `offset`; a box on the floor when `box`."""
    from manylights.scene.mitsuba_xml import parse_scene_string
    s = float(scale)
    ox, oy, oz = map(float, offset)
    o = f'x="{ox:.17g}" y="{oy:.17g}" z="{oz:.17g}"'
    box_xml = (f'<shape type="cube"><transform name="to_world"><scale value="{0.5 * s:.17g}"/>'
               f'<translate x="{ox - 1.0 * s:.17g}" y="{oy + 0.5 * s:.17g}" z="{oz + 0.3 * s:.17g}"/>'
               f'</transform><ref id="box"/></shape>' if box else "")
    text = f"""<scene version="3.0.0">
  <integrator type="direct"/>
  <sensor type="perspective">
    <float name="fov" value="60"/>
    <transform name="to_world"><lookat origin="{ox:.17g} {oy + 5.5 * s:.17g} {oz + 6.5 * s:.17g}"
        target="{ox:.17g} {oy:.17g} {oz:.17g}" up="0 1 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="{spp}"/></sampler>
    <film type="hdrfilm"><integer name="width" value="{width}"/>
      <integer name="height" value="{height}"/><rfilter type="box"/></film>
  </sensor>
  <bsdf type="diffuse" id="floor"><rgb name="reflectance" value="0.7 0.7 0.7"/></bsdf>
  <bsdf type="diffuse" id="box"><rgb name="reflectance" value="0.6 0.45 0.3"/></bsdf>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/>
    <scale value="{4.0 * s:.17g}"/><translate {o}/></transform><ref id="floor"/></shape>
  {box_xml}
</scene>
"""
    return parse_scene_string(text, "<stability>")


def add_quad_lights(scene: Scene, p, e1, e2, radiance) -> Scene:
    """Append parallelogram lights p + a e1 + b e2 (emitting along cross(e1, e2)), each with
    its two triangles (black BSDF), to `scene` in place."""
    p, e1, e2 = (np.asarray(a, np.float64).reshape(-1, 3) for a in (p, e1, e2))
    L = np.asarray(radiance, np.float64).reshape(-1, 3)
    n = p.shape[0]
    first = len(scene.lights)
    old = scene.lights
    scene.lights = Lights(np.concatenate([old.type, np.full(n, LIGHT_PARALLELOGRAM, np.int32)]),
                          np.concatenate([old.p, p]), np.concatenate([old.e1, e1]),
                          np.concatenate([old.e2, e2]), np.concatenate([old.emission, L]))
    scene.materials = list(scene.materials) + [Material(np.zeros(3), name="light")]
    mat = len(scene.materials) - 1
    a, b, c, d = p, p + e1, p + e1 + e2, p + e2
    tris = np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])
    ids = np.arange(first, first + n, dtype=np.int32)
    scene.triangles = np.concatenate([scene.triangles, tris])
    scene.tri_material = np.concatenate([scene.tri_material, np.full(2 * n, mat, np.int32)])
    scene.tri_light = np.concatenate([scene.tri_light, ids, ids])
    return scene


def _down_quads(centres, size):
    """Squares of side `size` (scalar or (N,)) centred at `centres`, facing -y."""
    c = np.asarray(centres, np.float64).reshape(-1, 3)
    s = np.broadcast_to(np.asarray(size, np.float64), (c.shape[0],))[:, None]
    e1 = np.zeros_like(c); e1[:, 2] = 1.0
    e2 = np.zeros_like(c); e2[:, 0] = 1.0        # cross(z, x) = +y ... so swap for -y
    e1, e2 = e2 * s, e1 * s                       # cross(x, z) = -y: facing down
    return c - 0.5 * (e1 + e2), e1, e2


def _grey(power_scale, n=None):
    v = np.asarray(power_scale, np.float64).reshape(-1)
    return np.repeat(v[:, None], 3, axis=1)


def _scatter_lights(scene, n, rng, size, decades, total_power=60.0, extent=3.5):
    centres = np.column_stack([rng.uniform(-extent, extent, n), rng.uniform(0.8, 2.5, n),
                               rng.uniform(-extent, extent, n)])
    scale = 10.0 ** rng.uniform(0.0, decades, n)
    scale *= total_power / (math.pi * size * size * scale.sum())
    return add_quad_lights(scene, *_down_quads(centres, size), _grey(scale))


def case_one_light(w, h, spp, quick):
    s = base_scene(w, h, spp)
    return add_quad_lights(s, *_down_quads([[0.3, 2.5, 0.0]], 0.5), _grey([20.0]))


def case_many_lights(w, h, spp, quick):
    s = base_scene(w, h, spp)
    return _scatter_lights(s, 10_000 if quick else 100_000, np.random.default_rng(11), 0.02, 4.0)


def case_decades_12(w, h, spp, quick):
    s = base_scene(w, h, spp)
    return _scatter_lights(s, 500, np.random.default_rng(12), 0.05, 12.0)


def case_zero_power(w, h, spp, quick):
    s = _scatter_lights(base_scene(w, h, spp), 200, np.random.default_rng(13), 0.05, 2.0)
    zero = np.zeros(len(s.lights), bool)
    zero[::2] = True
    s.lights.emission[zero] = 0.0
    return s


def case_touching_floor(w, h, spp, quick):
    """Lights lying on the floor (facing down, 1e-6 above it, and exactly at it), lights
    standing across the floor plane (half below it), and one 1e-4 above the box top."""
    s = base_scene(w, h, spp)
    rng = np.random.default_rng(14)
    n = 40
    c = np.column_stack([rng.uniform(-3, 3, n), np.where(np.arange(n) % 2, 1e-6, 0.0),
                         rng.uniform(-3, 3, n)])
    add_quad_lights(s, *_down_quads(c, 0.4), _grey(np.full(n, 5.0)))
    # Upright squares facing +x, crossing y = 0: half of each is below the floor.
    m = 40
    p = np.column_stack([rng.uniform(-3, 3, m), np.full(m, -0.2), rng.uniform(-3, 3, m)])
    e1 = np.tile([0.0, 0.4, 0.0], (m, 1))
    e2 = np.tile([0.0, 0.0, 0.4], (m, 1))     # cross(y, z) = +x
    add_quad_lights(s, p, e1, e2, _grey(np.full(m, 5.0)))
    # Just above the top of the box (y = 1), facing down onto it, and one overhead light.
    add_quad_lights(s, *_down_quads([[-1.0, 1.0 + 1e-4, 0.3]], 0.3), _grey([10.0]))
    return add_quad_lights(s, *_down_quads([[0.0, 3.0, 0.0]], 0.5), _grey([10.0]))


def case_tiny_and_huge(w, h, spp, quick):
    """Lights of side 1e-6 (radiance ~1e12, so they matter) with a huge one (side 20)."""
    s = base_scene(w, h, spp)
    rng = np.random.default_rng(15)
    n = 50
    c = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(0.5, 2.0, n), rng.uniform(-3, 3, n)])
    add_quad_lights(s, *_down_quads(c, 1e-6), _grey(np.full(n, 1.0 / (math.pi * 1e-12))))
    return add_quad_lights(s, *_down_quads([[0.0, 6.0, 0.0]], 20.0), _grey([0.05]))


def case_grazing(w, h, spp, quick):
    """Light planes perpendicular to the floor (normals horizontal), their lower edge on it."""
    s = base_scene(w, h, spp, box=False)
    rng = np.random.default_rng(16)
    n = 30
    ang = rng.uniform(0, 2 * math.pi, n)
    normal = np.column_stack([np.cos(ang), np.zeros(n), np.sin(ang)])
    up = np.tile([0.0, 1.0, 0.0], (n, 1))
    t = np.cross(up, normal)                   # cross(t, up) = normal
    size = 0.6
    base = np.column_stack([rng.uniform(-3, 3, n), np.zeros(n), rng.uniform(-3, 3, n)])
    p = base - 0.5 * size * t
    return add_quad_lights(s, p, t * size, up * size, _grey(np.full(n, 8.0)))


def case_all_occluded(w, h, spp, quick):
    """Every light enclosed in a closed black box (driver/generate.py, occluded = 1): the
    receiver gets no light at all, and the emitters are not seen, so the image is 0."""
    from manylights.scene.generate import ManyLightsSpec, many_lights_xml
    from manylights.scene.mitsuba_xml import parse_scene_string
    text = many_lights_xml(ManyLightsSpec(lights=100, occluded=1.0, width=w, height=h, spp=spp,
                                          seed=17))
    s = parse_scene_string(text, "<stability:all-occluded>")
    s.hide_emitters = True
    return s


def case_far_coordinates(w, h, spp, quick):
    """The scene moved to x = z = 1e5 (a float32 ulp there is 7.8e-3) with 100 lights of side
    1e-3. (Scaling the whole scene down to 1e-3 detail there as well gives a black image from
    every estimator: shading points are then off by ulps comparable to the scene itself.)"""
    off = np.array([1e5, 0.0, 1e5])
    s = base_scene(w, h, spp, offset=off)
    rng = np.random.default_rng(18)
    n = 100
    c = np.column_stack([rng.uniform(-3.5, 3.5, n), rng.uniform(0.8, 2.5, n),
                         rng.uniform(-3.5, 3.5, n)]) + off
    return add_quad_lights(s, *_down_quads(c, 1e-3), _grey(np.full(n, 60.0 / (n * math.pi * 1e-6))))


@dataclass(frozen=True)
class Case:
    name: str
    build: object
    summary: str
    spp: int = 32
    ref_spp: int = 64
    must_be_zero: bool = False
    film: tuple | None = None     # (width, height) for this case, whatever the study's


CASES = (
    Case("one-light", case_one_light, "1 light"),
    Case("many-lights", case_many_lights, "10^5 lights (quick: 10^4), 4 decades, 16x12 film",
         4, 2, film=(16, 12)),
    Case("decades-12", case_decades_12, "500 lights, powers over 12 decades"),
    Case("zero-power", case_zero_power, "200 lights, every other one of zero power"),
    Case("touching-floor", case_touching_floor,
         "lights on the floor (0 and 1e-6 above), across it, 1e-4 above the box"),
    Case("tiny-and-huge", case_tiny_and_huge, "50 lights of side 1e-6 and one of side 20"),
    Case("grazing", case_grazing, "light planes perpendicular to the floor"),
    Case("all-occluded", case_all_occluded, "100 lights, each in a closed box (image 0)",
         must_be_zero=True),
    Case("far-coordinates", case_far_coordinates,
         "scene at x = z = 1e5, lights of side 1e-3"),
)


# --- measuring ------------------------------------------------------------------------------

@dataclass
class Row:
    case: str
    estimator: str
    spp: int
    nonfinite: int
    z: float
    relmse: float
    seconds: float
    mean: float
    notes: list = field(default_factory=list)
    dropped: int = 0       # light samples dropped for an undefined or overflowing density

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        for k in ("z", "relmse", "seconds", "mean"):
            v = d[k]
            d[k] = None if v is None or not math.isfinite(v) else float(v)
        return d


CHANNELS = 3


def whole_image_z(mean_a, var_a, mean_b, var_b) -> float:
    """Z of the difference of two independent renders' image sums, per channel; the channel
    of largest |Z| is returned. (Channels are not summed together: the samples of one pixel
    are strongly correlated across channels, grey light on a grey floor to 0.9999, and the
    variance channels say nothing of that covariance, so a sum over channels would have up
    to 3 times the variance its Z assumes.) Pixels are independent (one Philox stream each)."""
    axes = tuple(range(np.ndim(mean_a) - 1))
    diff = np.sum(np.asarray(mean_a, np.float64) - np.asarray(mean_b, np.float64), axis=axes)
    sd = np.sqrt(np.sum(var_a, axis=axes, dtype=np.float64) + np.sum(var_b, axis=axes, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(sd > 0, diff / sd, np.where(diff == 0, 0.0, np.inf))
    return float(z[np.argmax(np.abs(z))])


def z_bound(num_tests: int, alpha: float = ALPHA) -> float:
    """Two-sided critical |Z| for `num_tests` tests at family-wise level alpha (Sidak)."""
    from .stats import normal_sf, sidak_alpha
    a = sidak_alpha(alpha, num_tests) / 2.0
    lo, hi = 0.0, 40.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if float(normal_sf(mid)) > a:
            lo = mid
        else:
            hi = mid
    return hi


def estimator_names() -> list[str]:
    from manylights.lights.registry import REGISTRY
    return [REFERENCE] + sorted(n for n in REGISTRY if n != REFERENCE)


def run_case(case: Case, estimators=None, quick: bool = False, width: int = 48,
             height: int = 36, spp: int | None = None, ref_spp: int | None = None,
             device: str | None = None, log=None) -> list[Row]:
    from manylights.renderer.passes import DeviceScene, Renderer
    from manylights.renderer.loop import render
    from .metrics import relmse
    spp = spp or case.spp
    ref_spp = ref_spp or case.ref_spp
    width, height = case.film or (width, height)
    scene = case.build(width, height, spp, quick)
    ds = DeviceScene(scene, device)
    names = estimators or estimator_names()
    results = {}
    rows = []
    for name in [REFERENCE] + [n for n in names if n != REFERENCE]:
        t0 = time.perf_counter()
        r = Renderer(scene, name, device_scene=ds)
        n_spp = ref_spp if name == REFERENCE else spp
        res = render(scene, spp=n_spp, renderer=r,
                     seed=SEED_REFERENCE if name == REFERENCE else SEED_ESTIMATOR)
        seconds = time.perf_counter() - t0
        results[name] = res
        ref = results[REFERENCE]
        notes = []
        if name == REFERENCE:
            z, err = 0.0, 0.0
        else:
            z = whole_image_z(res.mean, res.variance, ref.mean, ref.variance)
            err = relmse(res.mean, ref.mean)
        if case.must_be_zero and np.any(res.mean != 0):
            notes.append(f"image not 0: max {float(res.mean.max()):.3g}")
        row = Row(case.name, name, n_spp, int(res.metadata["nonfinite_samples"]), z, err,
                  res.metadata["seconds"], float(res.mean.mean()), notes,
                  int(res.metadata["dropped_light_samples"]))
        rows.append(row)
        if log:
            log(f"{case.name:16s} {name:17s} spp {n_spp:3d}  nonfinite {row.nonfinite}  "
                f"Z {row.z:+7.2f}  relMSE {row.relmse:.3g}  {seconds:6.2f} s"
                + (f"  {'; '.join(notes)}" if notes else ""))
    return rows


def run_study(quick: bool = False, cases=None, estimators=None, device=None, log=None) -> dict:
    chosen = [c for c in CASES if cases is None or c.name in cases]
    t0 = time.perf_counter()
    rows = []
    for c in chosen:
        kw = {}
        if quick:
            kw = dict(width=24, height=18, spp=max(2, c.spp // 2), ref_spp=max(2, c.ref_spp // 2))
        rows += run_case(c, estimators, quick=quick, device=device, log=log, **kw)
    tested = [r for r in rows if r.estimator != REFERENCE]
    bound = z_bound(CHANNELS * len(tested))
    failures = [r for r in rows if r.nonfinite or r.notes or
                (r.estimator != REFERENCE and not abs(r.z) <= bound)]
    return {"quick": quick, "alpha": ALPHA, "z_bound": bound, "seconds": time.perf_counter() - t0,
            "cases": {c.name: c.summary for c in chosen},
            "rows": [r.as_dict() for r in rows],
            "failures": [f"{r.case}/{r.estimator}" for r in failures]}


def markdown(study: dict) -> str:
    out = [f"# Stability study{' (quick)' if study['quick'] else ''}", "",
           f"Bias: whole-image Z of each estimator against `{REFERENCE}` (independent seeds); "
           f"|Z| must stay below {study['z_bound']:.2f} (Sidak, family-wise alpha "
           f"{study['alpha']}; the worst of the three channels). relMSE at the estimator's spp "
           f"against the `{REFERENCE}` render. Seconds: wall time of the render, program "
           f"build excluded. Total {study['seconds']:.1f} s.", "",
           "| case | estimator | spp | non-finite | dropped | Z | relMSE | seconds | notes |",
           "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in study["rows"]:
        z = "—" if r["estimator"] == REFERENCE else (f"{r['z']:+.2f}" if r["z"] is not None else "inf")
        e = "—" if r["estimator"] == REFERENCE else (f"{r['relmse']:.3g}" if r["relmse"] is not None else "nan")
        out.append(f"| {r['case']} | {r['estimator']} | {r['spp']} | {r['nonfinite']} | "
                   f"{r['dropped']} | {z} | "
                   f"{e} | {r['seconds']:.2f} | {'; '.join(r['notes'])} |")
    out += ["", "Cases:", ""] + [f"- `{k}`: {v}" for k, v in study["cases"].items()]
    out += ["", "Failures: " + (", ".join(study["failures"]) if study["failures"] else "none"), ""]
    return "\n".join(out)


def cmd_stability(args) -> int:
    import sys
    from pathlib import Path
    from manylights.errors import ManylightsError
    from manylights.renderer.output import atomic_path, write_json
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise ManylightsError(f"{out}: not a folder")
    cases = args.cases.split(",") if args.cases else None
    known = {c.name for c in CASES}
    if cases and not set(cases) <= known:
        raise ManylightsError(f"unknown case(s) {', '.join(sorted(set(cases) - known))} "
                              f"(choose from {', '.join(sorted(known))})")
    out.mkdir(parents=True, exist_ok=True)
    log = None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    study = run_study(args.quick, cases, device=args.device, log=log)
    write_json(out / "stability.json", {k: v for k, v in study.items()})
    with atomic_path(out / "stability.md") as tmp:
        Path(tmp).write_text(markdown(study), encoding="utf-8")
    if not args.quiet:
        print(f"{out}/stability.md: {len(study['rows'])} renders, failures: "
              f"{', '.join(study['failures']) or 'none'}", file=sys.stderr)
    return 1 if study["failures"] else 0


def add_command(subparsers) -> None:
    s = subparsers.add_parser(
        "stability", help="extreme scenes with every estimator: NaN/Inf, bias, relMSE, time",
        description="Render generated extreme scenes (1 light, 10^5 lights, 12 decades of "
                    "power, zero-power lights, lights touching the floor, tiny and huge "
                    "lights, grazing lights, all lights occluded, far coordinates) with every "
                    "estimator; write stability.md and stability.json. Exit 1 if any render "
                    "has non-finite samples or a bias beyond the Sidak-corrected bound.")
    s.add_argument("-o", "--output", default="stability", help="output folder (default: stability)")
    s.add_argument("--quick", action="store_true", help="smaller films and cases (< 60 s)")
    s.add_argument("--cases", help="comma-separated subset of the cases")
    s.add_argument("--device", help="OpenCL device whose 'platform: name' contains this")
    s.add_argument("-q", "--quiet", action="store_true", help="no per-render lines")
    s.set_defaults(func=cmd_stability)
