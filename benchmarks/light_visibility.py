"""Where the light samplers' probability mass goes: on lights that cannot contribute, on lights
that are occluded, and on lights that are visible, at the points a camera sees.

    python benchmarks/light_visibility.py [--scenes rooms-1k,rooms-10k,many-1000]
        [--estimators uniform,power,tree] [--points 2000] [--points-per-scene NAME=K,...]
        [--light-points 3] [--seed 1] [--json OUT.json] [--markdown OUT.md]

Every estimator here ranks lights by their unoccluded contribution at best; in a building
most lights near a point are behind a wall. For each scene:

- K shading points: camera rays through uniformly random film positions (fixed seed), traced
  with the renderer's own closest-hit traversal (cl/accel/trace_rays.cl); hits on a light's
  surface, on the back of a one-sided material (which the renderer does not shade) and on a
  black material (the boxes around many-1000's enclosed lights: every estimate there is 0,
  and `contribution` chooses no light) are passed over until K points are found;
- the exact pmf of every light at every point, from each estimator's `light_sampler_pmf` in
  the render's own program (tests/samplers.py's SamplerHarness);
- every (point, light) pair classified:
  * cannot contribute: the point is not in front of the light's emitting side, or every
    corner of the light is behind (or on) the point's tangent plane, or the light emits
    nothing;
  * otherwise, shadow rays are traced, as the renderer traces them (cl/integrators/nee.cl's
    visible(): from the point lifted by its ray epsilon, stopping two epsilons short), to
    s x s points on the light (the centres of an s x s grid of strata; `--light-points s`,
    s = 1 is the light's centre), those above the point's horizon; the pair's mass is split
    between occluded and visible by the share of those rays blocked, an estimate of the
    chance that the renderer's shadow ray to a uniform point on the light is blocked (a
    pair whose grid points are all below the horizon, its light just grazing it, counts as
    cannot contribute).
The table gives each estimator's mass on the three classes as shares of its total mass (the
mean over points of sum_l pmf, which is 1 but where the estimator returns "no light"), and the
share of its mass on lights that are partly blocked (some rays blocked, some not).

No figure here is a timing; each scene's seconds are recorded only to plan runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
sys.path.insert(0, str(BENCH))
sys.path.insert(0, str(ROOT / "tests"))
from bench_common import machine, markdown_table  # noqa: E402
from ray_throughput import PoclTracer, ray_epsilon, ray_records  # noqa: E402
from samplers import SamplerHarness  # noqa: E402  (the tests' harness: the render's program)

from manylights.lights import registry  # noqa: E402
from manylights.renderer.records import camera_record  # noqa: E402
from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_POINT, LIGHT_TRIANGLE  # noqa: E402

SCENES = {"rooms-1k": ROOT / "scenes" / "rooms-1k.xml",
          "rooms-10k": ROOT / "scenes" / "rooms-10k.xml",
          "many-1000": ROOT / "scenes" / "many-1000.xml",
          "wall-lights-1k": ROOT / "scenes" / "wall-lights-1k.xml",
          "cornell-36": ROOT / "scenes" / "cornell-36.xml"}
DEFAULT_ESTIMATORS = ("uniform", "power", "tree")
CLASSES = ("cannot", "occluded", "visible")
MAX_RAYS = 1 << 21            # shadow rays per batch (32 bytes each)
MAX_PMFS = 1 << 24            # (point, light) pmfs per launch


# ---------------------------------------------------------------------------------------------
# Shading points

def _camera_directions(scene, n: int, rng) -> np.ndarray:
    """n unit directions through uniformly random film positions, as cl/renderer/camera.cl."""
    cam = camera_record(scene.sensor)[0]
    fx, fy = rng.random(n), rng.random(n)       # film position over [0, 1)^2
    sx = (2.0 * fx - 1.0) * float(cam["tan_x"])
    sy = (1.0 - 2.0 * fy) * float(cam["tan_y"])
    d = (cam["forward"].astype(np.float64) + sx[:, None] * cam["right"].astype(np.float64)
         + sy[:, None] * cam["up"].astype(np.float64))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def shading_points(scene, tracer: PoclTracer, k: int, seed: int) -> np.ndarray:
    """(k, 9) points (position, normal facing the camera, albedo) that camera rays hit and
    whose light the renderer estimates: not a light's surface, not the back of a one-sided
    material, not a material that reflects nothing (where every estimate is 0)."""
    cam = camera_record(scene.sensor)[0]
    origin = cam["origin"].astype(np.float64)
    rng = np.random.default_rng(seed)
    reflectance = np.array([m.reflectance for m in scene.materials]).reshape(-1, 3)
    twosided = np.array([m.twosided for m in scene.materials], bool)
    out, tried = [], 0
    while sum(len(o) for o in out) < k:
        if tried > 100 * k:
            raise RuntimeError(f"fewer than {k} shading points in {tried} camera rays")
        d = _camera_directions(scene, 2 * k, rng)
        tried += len(d)
        t, tri, _ = tracer.closest(tracer.upload(ray_records(np.broadcast_to(origin, d.shape),
                                                             d, 0.0, np.inf)))
        hit = np.isfinite(t)
        d, t, tri = d[hit], t[hit].astype(np.float64), tri[hit]
        v = scene.triangles[tri]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        mat = scene.tri_material[tri]
        facing = (n * d).sum(axis=1) < 0
        n = np.where((twosided[mat] & ~facing)[:, None], -n, n)
        keep = ((scene.tri_light[tri] < 0) & (facing | twosided[mat])
                & (reflectance[mat] > 0).any(axis=1))
        p = origin + t[:, None] * d
        p -= ((p - v[:, 0]) * n).sum(axis=1, keepdims=True) * n   # onto the triangle's plane
        out.append(np.concatenate([p, n, reflectance[mat]], axis=1)[keep])
    return np.concatenate(out)[:k]


# ---------------------------------------------------------------------------------------------
# Classification

def light_grid_points(lights, s: int) -> np.ndarray:
    """(N, s*s, 3): the centres of an s x s grid of strata on each light (folded into the
    triangle for triangle lights, so that they stay uniform over it; the position itself,
    repeated, for point lights)."""
    u = (np.arange(s) + 0.5) / s
    a, b = (g.ravel() for g in np.meshgrid(u, u, indexing="ij"))
    tri = (lights.type == LIGHT_TRIANGLE)[:, None]
    fold = tri & (a + b > 1)[None, :]
    wa = np.where(fold, 1 - a, a)
    wb = np.where(fold, 1 - b, b)
    return (lights.p[:, None] + wa[..., None] * lights.e1[:, None]
            + wb[..., None] * lights.e2[:, None])


def _corners(lights) -> np.ndarray:
    """(N, 4, 3): the corners of each light (a triangle's third repeated; a point four times)."""
    p, e1, e2 = lights.p, lights.e1, lights.e2
    fourth = np.where((lights.type == LIGHT_PARALLELOGRAM)[:, None], p + e1 + e2, p + e2)
    return np.stack([p, p + e1, p + e2, fourth], axis=1)


def classify(scene, points: np.ndarray, tracer: PoclTracer, s: int = 3):
    """For every (point, light): whether it can contribute (P, N) bool, and the share of the
    shadow rays to its grid points above the horizon that are blocked (P, N) float64 (0 where
    it cannot contribute)."""
    lights = scene.lights
    n_lights = len(lights)
    grid = light_grid_points(lights, s)                     # (N, S, 3)
    corners = _corners(lights)
    ln = lights.normal
    area = lights.type != LIGHT_POINT
    emits = (lights.emission > 0).any(axis=1)
    can = np.zeros((len(points), n_lights), bool)
    blocked = np.zeros((len(points), n_lights))
    step = max(1, MAX_RAYS // max(1, n_lights * grid.shape[1]))
    for k0 in range(0, len(points), step):
        x, nrm = points[k0:k0 + step, :3], points[k0:k0 + step, 3:6]
        front = ~area[None] | (np.einsum("lc,plc->pl", ln, x[:, None] - lights.p[None]) > 0)
        above_corner = (np.einsum("pc,plvc->plv", nrm, corners[None] - x[:, None, None]) > 0)
        cand = front & above_corner.any(axis=2) & emits[None]          # (P, N)
        rel = grid[None] - x[:, None, None]                            # (P, N, S, 3)
        above = (np.einsum("pc,plsc->pls", nrm, rel) > 0) & cand[..., None]
        cand &= above.any(axis=2)
        kk, ll, ss = np.nonzero(above)
        eps = ray_epsilon(x)
        origin = x[kk] + nrm[kk] * eps[kk, None]
        to = grid[ll, ss] - origin
        length = np.linalg.norm(to, axis=1)
        tmax = length - 2 * eps[kk]
        ok = tmax > 0   # else the renderer counts the light as not visible
        with np.errstate(invalid="ignore", divide="ignore"):
            d = to / length[:, None]
        occluded = ~ok
        idx = np.flatnonzero(ok)
        for r0 in range(0, idx.size, MAX_RAYS):
            sel = idx[r0:r0 + MAX_RAYS]
            occ, _ = tracer.occluded(tracer.upload(ray_records(origin[sel], d[sel], 0.0,
                                                               tmax[sel])))
            occluded[sel] = occ
        hits = np.zeros(cand.shape)
        np.add.at(hits, (kk, ll), occluded)
        rays = above.sum(axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(cand, hits / np.maximum(rays, 1), 0.0)
        can[k0:k0 + step] = cand
        blocked[k0:k0 + step] = share
    return can, blocked


def mass_shares(pmf: np.ndarray, can: np.ndarray, blocked: np.ndarray) -> dict:
    """The pmf mass (summed over points, in float64) on each class, as shares of the total,
    and the share on partly blocked lights."""
    pmf = pmf.astype(np.float64)
    total = pmf.sum()
    mass = {"cannot": pmf[~can].sum(),
            "occluded": (pmf * blocked)[can].sum(),
            "visible": (pmf * (1.0 - blocked))[can].sum(),
            "partly": pmf[can & (blocked > 0) & (blocked < 1)].sum()}
    out = {c: (mass[c] / total if total > 0 else float("nan")) for c in mass}
    out["total_mass"] = float(total)
    return out


# ---------------------------------------------------------------------------------------------
# The benchmark

def pmfs_in_chunks(harness: SamplerHarness, points: np.ndarray) -> np.ndarray:
    n = harness.n
    step = max(1, MAX_PMFS // max(1, n))
    return np.concatenate([harness.pmfs(points[i:i + step]) for i in range(0, len(points), step)])


def measure(scene, estimators, points: int, light_points: int, seed: int,
            tracer: PoclTracer | None = None) -> dict:
    t0 = time.perf_counter()
    tracer = tracer or PoclTracer(scene)
    pts = shading_points(scene, tracer, points, seed)
    can, blocked = classify(scene, pts, tracer, light_points)
    pairs = can.size
    result = {"lights": len(scene.lights), "triangles": scene.num_triangles,
              "points": len(pts), "light_points": light_points ** 2,
              # Points no light can reach (a ceiling seen from below, the underside of a
              # door's head): every estimator's mass there is on "cannot", or none.
              "points_without_contributing_light": int((~can.any(axis=1)).sum()),
              "pairs": {"cannot": float((~can).sum() / pairs),
                        "occluded": float(blocked[can].sum() / pairs),
                        "visible": float((1 - blocked[can]).sum() / pairs)},
              "estimators": {}}
    for name in estimators:
        h = SamplerHarness(tracer.ctx, scene, name)
        pmf = pmfs_in_chunks(h, pts)
        if not np.isfinite(pmf).all():
            raise RuntimeError(f"{name}: a non-finite pmf")
        r = mass_shares(pmf, can, blocked)
        sums = pmf.astype(np.float64).sum(axis=1)
        # The share of the mass spent where no light can contribute at all (all "cannot").
        unreachable = ~can.any(axis=1)
        r["cannot_at_unreachable_points"] = float(sums[unreachable].sum()
                                                  / max(sums.sum(), 1e-300))
        r["no_light_points"] = int((sums == 0).sum())
        r["pmf_sum_max_error"] = float(np.abs(sums[sums > 0] - 1).max(initial=0.0))
        result["estimators"][name] = r
    result["seconds"] = time.perf_counter() - t0
    return result


def table_rows(results: dict) -> list[dict]:
    rows = []
    for scene, r in results.items():
        for name, e in r["estimators"].items():
            rows.append({"scene": scene, "lights": r["lights"], "points": r["points"],
                         "estimator": name,
                         "cannot contribute %": 100 * e["cannot"],
                         "occluded %": 100 * e["occluded"],
                         "visible %": 100 * e["visible"],
                         "on partly blocked lights %": 100 * e["partly"],
                         "points no light can reach": r["points_without_contributing_light"],
                         "points given no light": e["no_light_points"]})
    return rows


def estimator_names(text: str) -> list[str]:
    names = [x for x in text.split(",") if x]
    for n in names:
        e = registry.get(n)
        if not e.selects_one:
            raise SystemExit(f"light_visibility: {n} has no pmf(point, light) to measure")
    return names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default=",".join(SCENES),
                    help=f"names ({', '.join(SCENES)}) or scene files")
    ap.add_argument("--estimators", default=",".join(DEFAULT_ESTIMATORS))
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--points-per-scene", default="",
                    help="NAME=K,... to use fewer points on a slow scene")
    ap.add_argument("--light-points", type=int, default=3,
                    help="s: shadow rays to the s x s strata centres of each light")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", default=None)
    args = ap.parse_args(argv)
    from manylights.scene.mitsuba_xml import load_scene
    names = estimator_names(args.estimators)
    per_scene = dict(kv.split("=") for kv in args.points_per_scene.split(",") if kv)
    results = {}
    for scene_name in [x for x in args.scenes.split(",") if x]:
        path = SCENES.get(scene_name, Path(scene_name))
        k = int(per_scene.get(scene_name, args.points))
        print(f"{scene_name}: {k} points ...", file=sys.stderr, flush=True)
        results[scene_name] = measure(load_scene(path), names, k, args.light_points, args.seed)
        results[scene_name]["path"] = str(path)
    command = "python benchmarks/light_visibility.py " + " ".join(
        a if " " not in a else repr(a) for a in (argv if argv is not None else sys.argv[1:]))
    record = {"command": command.strip(), "machine": machine(), "scenes": results}
    table = markdown_table(table_rows(results))
    print(table)
    if args.json:
        Path(args.json).write_text(json.dumps(record, indent=2) + "\n")
    if args.markdown:
        Path(args.markdown).write_text(f"`{record['command']}`\n\n{table}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
