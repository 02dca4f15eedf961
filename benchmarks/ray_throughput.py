"""Ray throughput: primary rays (closest hit) and shadow rays (any hit) per second, ours beside
Embree's, on the same rays against the same triangles, measured in one run.

    python benchmarks/ray_throughput.py [--quick] [--repeats R] [--scenes cornell-36,mesh-100k]
                                        [--no-embree] [--no-one-thread] [--json OUT.json]

Scenes: cornell-36 (scenes/cornell-36.xml) and a generated 100,352-triangle terrain (a
heightfield of sums of sines) in an open box lit by 16 small ceiling lights.

Rays are made once on the host with numpy, so both tracers trace identical batches:
- primary: one camera ray per pixel and sample (pixel jittered by a seeded generator), as
  cl/renderer/camera.cl makes them;
- shadow: from each primary hit (our closest hits) to a point sampled uniformly on a light
  chosen uniformly, as the renderer's next-event estimation traces them: the origin pushed
  off the surface by the renderer's epsilon along the normal facing the viewer, tmax short
  of the light by two epsilons, and only where the light is above the surface's horizon and
  the point faces the light's emitting side (the renderer traces no others).
Every ray has tmin 0 (Embree's python binding fixes tnear at 0).

Ours: cl/accel/trace_rays.cl, the renderer's intersect_closest / occluded over the DeviceScene's
buffers, one work-item per ray, in work-groups of the renderer's size; its time is the
kernel's (OpenCL profiling events; the wall time of enqueue + read-back is in the JSON).
Embree (PyPI `embreex`, `pip install embreex`) traces one ray at a time from one thread;
its time is the wall time of `EmbreeScene.run`. The two are timed turn about, a median
over repeats after a warm-up. Per thread, two ways:
- PoCL on every compute unit, its rate divided by their number (what a render gets; when
  other work holds a core it understates a thread);
- a second process with PoCL held to one thread and one compute unit, beside Embree again
  in that process; there the rays per CPU-second of the whole process are compared too,
  which other work on the machine does not dilute.
Both sides must agree on hit/miss (closest hit) and occluded or not (shadow) for at least
99.9 % of rays; closest-hit distances and triangles are compared too.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import interleaved, machine, median, section, section_markdown  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "scenes" / "cornell-36.xml"

RAY_RECORD_DTYPE = np.dtype([("o", "<f4", (3,)), ("tmin", "<f4"),
                             ("d", "<f4", (3,)), ("tmax", "<f4")])
assert RAY_RECORD_DTYPE.itemsize == 32
LOCAL_SIZE = 64            # the renderer's work-group size (manylights.renderer.passes.LOCAL_SIZE)
AGREEMENT_TARGET = 0.999   # share of rays both tracers must agree on
TARGET_SHADOW_RATIO = 0.5  # shadow rays/s per thread >= 0.5x Embree's per thread


# ---------------------------------------------------------------------------------------------
# Scenes

def look_at(origin, target, up) -> np.ndarray:
    """Mitsuba's look_at: local +z towards the target, +y up, +x left."""
    origin, target, up = (np.asarray(v, np.float64) for v in (origin, target, up))
    d = target - origin
    d /= np.linalg.norm(d)
    left = np.cross(up, d)
    left /= np.linalg.norm(left)
    new_up = np.cross(d, left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, d, origin
    return m


def _quad(p, e1, e2) -> np.ndarray:
    """The two triangles of the parallelogram p + a e1 + b e2, normal cross(e1, e2)."""
    p, e1, e2 = (np.asarray(v, np.float64) for v in (p, e1, e2))
    return np.array([[p, p + e1, p + e1 + e2], [p, p + e1 + e2, p + e2]])


def terrain_triangles(k: int) -> np.ndarray:
    """A k x k-quad heightfield over [-1, 1]^2 in x and z (2 k^2 triangles, normals up):
    hills of a few octaves of sines, so that shadow rays are occluded by other hills."""
    x, z = np.meshgrid(np.linspace(-1, 1, k + 1), np.linspace(-1, 1, k + 1), indexing="ij")
    y = (0.35 * np.sin(3.1 * x + 0.4) * np.cos(2.7 * z - 0.3)
         + 0.15 * np.sin(9.3 * x + 1.1) * np.sin(8.1 * z + 0.5)
         + 0.03 * np.sin(29.0 * x + 13.0 * z))
    p = np.stack([x, y, z], axis=-1)
    a, b, c, d = p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]
    # (a, d, c): z then x, so that cross(d - a, c - a) points up (+y).
    tri = np.concatenate([np.stack([a, d, c], -2), np.stack([a, c, b], -2)])
    return tri.reshape(-1, 3, 3)


def mesh_scene(num_triangles: int = 100_000, width: int = 256, height: int = 192):
    """The terrain of about num_triangles triangles in a box open towards the camera, under a
    4 x 4 grid of small ceiling lights facing down."""
    from manylights.scene.model import LIGHT_PARALLELOGRAM, Lights, Material, Scene, Sensor
    k = max(1, int(round((num_triangles / 2) ** 0.5)))
    parts = [terrain_triangles(k)]
    lo, hi, top = -1.0, 1.0, 1.5
    walls = [
        _quad([lo, -0.5, lo], [0, 0, hi - lo], [0, top + 0.5, 0]),     # left, facing +x
        _quad([hi, -0.5, hi], [0, 0, lo - hi], [0, top + 0.5, 0]),     # right, facing -x
        _quad([hi, -0.5, lo], [lo - hi, 0, 0], [0, top + 0.5, 0]),     # back, facing +z
        _quad([lo, top, lo], [hi - lo, 0, 0], [0, 0, hi - lo]),        # ceiling, facing -y
    ]
    parts += walls
    n_geom = sum(p.shape[0] for p in parts)
    size = 0.12
    corners, e1s, e2s = [], [], []
    for i in range(4):
        for j in range(4):
            c = np.array([-0.75 + 0.5 * i - size / 2, top - 1e-3, -0.75 + 0.5 * j - size / 2])
            e1, e2 = np.array([size, 0, 0]), np.array([0, 0, size])  # cross: -y, downwards
            corners.append(c)
            e1s.append(e1)
            e2s.append(e2)
            parts.append(_quad(c, e1, e2))
    triangles = np.concatenate(parts)
    n_lights = len(corners)
    tri_light = np.full(triangles.shape[0], -1, np.int32)
    tri_light[n_geom:] = np.repeat(np.arange(n_lights, dtype=np.int32), 2)
    lights = Lights(np.full(n_lights, LIGHT_PARALLELOGRAM, np.int32), np.array(corners),
                    np.array(e1s), np.array(e2s), np.full((n_lights, 3), 10.0))
    sensor = Sensor(look_at([0.0, 1.3, 3.2], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]), 45.0, "x",
                    width, height, 1)
    return Scene(path=None, sensor=sensor, materials=[Material(np.full(3, 0.5))],
                 triangles=triangles, tri_material=np.zeros(triangles.shape[0], np.int32),
                 tri_light=tri_light, lights=lights)


def load_cornell(width: int, height: int):
    """cornell-36 with its film resized (square pixels: the field of view is along y)."""
    from manylights.scene.mitsuba_xml import load_scene
    scene = load_scene(CORNELL)
    scene.sensor.width, scene.sensor.height = width, height
    return scene


# ---------------------------------------------------------------------------------------------
# Rays

def ray_records(o, d, tmin, tmax) -> np.ndarray:
    r = np.zeros(np.shape(o)[0], RAY_RECORD_DTYPE)
    r["o"], r["d"], r["tmin"], r["tmax"] = o, d, tmin, tmax
    return r


def camera_rays(scene, spp: int, seed: int) -> np.ndarray:
    """spp jittered camera rays per pixel, computed as cl/renderer/camera.cl does (in float64, then
    stored as float32)."""
    from manylights.renderer.records import camera_record
    cam = camera_record(scene.sensor)[0]
    w, h = int(cam["width"]), int(cam["height"])
    rng = np.random.default_rng(seed)
    py, px = np.divmod(np.tile(np.arange(w * h), spp), w)
    fx = px + rng.random(px.size)
    fy = py + rng.random(py.size)
    sx = (2.0 * fx / w - 1.0) * float(cam["tan_x"])
    sy = (1.0 - 2.0 * fy / h) * float(cam["tan_y"])
    d = (cam["forward"].astype(np.float64) + sx[:, None] * cam["right"].astype(np.float64)
         + sy[:, None] * cam["up"].astype(np.float64))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(cam["origin"].astype(np.float64), d.shape)
    return ray_records(o, d, 0.0, np.inf)


def ray_epsilon(p: np.ndarray) -> np.ndarray:
    """cl/integrators/nee.cl's relative ray epsilon, 1e-5 (1 + max |p_i|)."""
    return 1e-5 * (1.0 + np.abs(p).max(axis=1))


def shadow_rays(scene, primary: np.ndarray, t: np.ndarray, tri: np.ndarray,
                seed: int) -> np.ndarray:
    """Shadow rays from the primary hits (t finite, tri the input-order triangle hit) to a
    point on a light chosen uniformly, the point uniform on the light (area lights: by area;
    point lights: the point), kept where the renderer would trace them, and made as it makes
    them."""
    from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_TRIANGLE
    lights = scene.lights
    hit = np.isfinite(t)
    o = primary["o"][hit].astype(np.float64)
    d = primary["d"][hit].astype(np.float64)
    p = o + t[hit, None].astype(np.float64) * d
    v = scene.triangles[tri[hit]].astype(np.float32).astype(np.float64)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n *= np.where((n * d).sum(axis=1) > 0, -1.0, 1.0)[:, None]   # towards the viewer
    rng = np.random.default_rng(seed)
    li = rng.integers(0, len(lights), p.shape[0])
    a, b = rng.random(p.shape[0]), rng.random(p.shape[0])
    kind = lights.type[li]
    su = np.sqrt(a)
    wa = np.where(kind == LIGHT_TRIANGLE, su * (1 - b), np.where(kind == LIGHT_PARALLELOGRAM, a, 0))
    wb = np.where(kind == LIGHT_TRIANGLE, su * b, np.where(kind == LIGHT_PARALLELOGRAM, b, 0))
    x = lights.p[li] + wa[:, None] * lights.e1[li] + wb[:, None] * lights.e2[li]
    eps = ray_epsilon(p)
    origin = p + n * eps[:, None]
    wi = x - p
    dist = np.linalg.norm(wi, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        wi /= dist[:, None]
    ln = lights.normal[li]
    area = kind != 2
    # As cl/integrators/nee.cl's visible(): from the lifted origin, aimed at the light point.
    to = x - origin
    length = np.linalg.norm(to, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        to /= length[:, None]
    keep = ((dist > 0) & (length > 2 * eps) & ((wi * n).sum(axis=1) > 0)
            & (~area | ((ln * -wi).sum(axis=1) > 0)))
    return ray_records(origin[keep], to[keep], 0.0, (length - 2 * eps)[keep])


# ---------------------------------------------------------------------------------------------
# Tracers

def trace_program_files(common_head) -> tuple[str, ...]:
    """The render program's common files up to accel/bvh.cl, then cl/accel/trace_rays.cl: the files after
    accel/bvh.cl (lights, estimator contract, next-event estimation) need an estimator to link."""
    head = list(common_head)
    return tuple(head[:head.index("accel/bvh.cl") + 1]) + ("accel/trace_rays.cl",)


class PoclTracer:
    """cl/accel/trace_rays.cl over a DeviceScene's buffers."""

    def __init__(self, scene, device: str | None = None):
        import pyopencl as cl
        from manylights.renderer.program import COMMON_HEAD, ProgramSpec, build
        from manylights.renderer.passes import DeviceScene
        self.cl = cl
        self.ds = DeviceScene(scene, device)
        self.ctx, self.queue = self.ds.ctx, self.ds.queue
        dev = self.ctx.devices[0]
        self.compute_units = int(dev.max_compute_units)
        self.device = str(self.ds.device_info)
        spec = ProgramSpec(trace_program_files(COMMON_HEAD), (), ())
        t0 = time.perf_counter()
        self.program = build(self.ctx, spec)
        self.k_closest = cl.Kernel(self.program, "trace_closest")
        self.k_occluded = cl.Kernel(self.program, "trace_occluded")
        self.compile_seconds = time.perf_counter() - t0
        self.slot_triangle = self.ds.wide_bvh.slot_triangle
        self.num_triangles = scene.num_triangles

    def upload(self, rays: np.ndarray):
        mf = self.cl.mem_flags
        rays = np.ascontiguousarray(rays, RAY_RECORD_DTYPE)
        return self.cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=rays), rays.size

    def _launch(self, kernel, batch, *outs):
        cl = self.cl
        buf, n = batch
        b = self.ds.buffers
        kernel.set_args(b["tri_packets"], b["tri_material"], b["tri_light"], b["nodes"],
                        np.int32(self.num_triangles), buf, np.uint32(n),
                        *[o for o, _ in outs])
        size = (n + LOCAL_SIZE - 1) // LOCAL_SIZE * LOCAL_SIZE
        ev = cl.enqueue_nd_range_kernel(self.queue, kernel, (size,), (LOCAL_SIZE,))
        for dev_buf, host in outs:
            cl.enqueue_copy(self.queue, host, dev_buf, wait_for=[ev])
        self.queue.finish()
        return (ev.profile.end - ev.profile.start) * 1e-9

    def closest(self, batch):
        """(t (inf on a miss), input-order triangle (-1 on a miss), kernel seconds)."""
        cl = self.cl
        n = batch[1]
        t = np.empty(n, np.float32)
        tri = np.empty(n, np.int32)
        bt = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, t.nbytes)
        bi = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, tri.nbytes)
        seconds = self._launch(self.k_closest, batch, (bt, t), (bi, tri))
        tri_in = np.where(tri >= 0, self.slot_triangle[np.maximum(tri, 0)], -1)
        return t, tri_in, seconds

    def occluded(self, batch):
        """(occluded flags as bool, kernel seconds)."""
        cl = self.cl
        n = batch[1]
        occ = np.empty(n, np.uint8)
        bo = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, occ.nbytes)
        seconds = self._launch(self.k_occluded, batch, (bo, occ))
        return occ.astype(bool), seconds


class EmbreeTracer:
    """Embree through PyPI's embreex: one scene of the same float32 triangles."""

    def __init__(self, triangles: np.ndarray):
        from embreex.mesh_construction import TriangleMesh
        from embreex.rtcore_scene import EmbreeScene
        t0 = time.perf_counter()
        self.scene = EmbreeScene()
        TriangleMesh(self.scene, np.ascontiguousarray(triangles, np.float32))
        # Embree builds its BVH on the scene's first query.
        one = np.zeros((1, 3), np.float32)
        self.scene.run(one, np.array([[0, 0, 1]], np.float32), dists=np.ones(1, np.float32))
        self.build_seconds = time.perf_counter() - t0

    @staticmethod
    def prepare(rays: np.ndarray):
        if np.any(rays["tmin"] != 0):
            raise ValueError("embreex traces from tnear 0 only")
        return (np.ascontiguousarray(rays["o"], np.float32),
                np.ascontiguousarray(rays["d"], np.float32),
                np.ascontiguousarray(rays["tmax"], np.float32))

    def closest(self, batch):
        o, d, tmax = batch
        res = self.scene.run(o, d, dists=tmax.copy(), output=1)
        prim = res["primID"]
        return np.where(prim >= 0, res["tfar"], np.inf).astype(np.float32), prim

    def occluded(self, batch):
        o, d, tmax = batch
        return self.scene.run(o, d, dists=tmax.copy(), query="OCCLUDED") != -1


def embree_unavailable() -> str | None:
    try:
        import embreex.rtcore_scene  # noqa: F401
    except Exception as e:  # ImportError, or a broken binary wheel
        return f"Embree: embreex not importable ({type(e).__name__}: {e}); pip install embreex"
    return None


# ---------------------------------------------------------------------------------------------
# Agreement

def closest_agreement(t_a, tri_a, t_b, tri_b) -> dict:
    hit_a, hit_b = np.isfinite(t_a), np.isfinite(t_b)
    both = hit_a & hit_b
    rel = np.abs(t_a[both].astype(np.float64) - t_b[both]) / np.maximum(t_b[both], 1e-30)
    return {"rays": int(t_a.size), "hits": int(hit_a.sum()),
            "hit_miss_agree": float((hit_a == hit_b).mean()) if t_a.size else 1.0,
            "same_triangle": float((tri_a[both] == tri_b[both]).mean()) if both.any() else 1.0,
            "t_rel_err_median": float(np.median(rel)) if rel.size else 0.0,
            "t_rel_err_p999": float(np.quantile(rel, 0.999)) if rel.size else 0.0,
            "t_within_1e-4": float((rel <= 1e-4).mean()) if rel.size else 1.0}


def occluded_agreement(occ_a, occ_b) -> dict:
    return {"rays": int(occ_a.size), "occluded": int(occ_a.sum()),
            "hit_miss_agree": float((occ_a == occ_b).mean()) if occ_a.size else 1.0}


# ---------------------------------------------------------------------------------------------
# The benchmark

def sizes(quick: bool) -> dict:
    if quick:
        return {"width": 256, "height": 192, "spp": 2, "repeats": 5}
    return {"width": 320, "height": 240, "spp": 8, "repeats": 7}


def bench_scene(name: str, scene, spp: int, repeats: int, use_embree: bool,
                device: str | None = None, seed: int = 7) -> dict:
    """Trace one scene's primary and shadow batches with ours and Embree, turn about."""
    t0 = time.perf_counter()
    ours = PoclTracer(scene, device)
    setup = time.perf_counter() - t0
    primary = camera_rays(scene, spp, seed)
    pb = ours.upload(primary)
    t_ours, tri_ours, _ = ours.closest(pb)
    shadow = shadow_rays(scene, primary, t_ours, tri_ours, seed + 1)
    sb = ours.upload(shadow)
    bvh = ours.ds.bvh
    digest = hashlib.sha256(primary.tobytes() + shadow.tobytes()).hexdigest()[:16]
    info = {"scene": name, "triangles": scene.num_triangles, "lights": len(scene.lights),
            "device": ours.device, "compute_units": ours.compute_units,
            "bvh_sah_cost": bvh.sah_cost, "bvh_nodes": bvh.num_nodes, "bvh_depth": bvh.depth,
            "bvh_build_seconds": ours.ds.bvh_seconds, "setup_seconds": setup,
            "program_seconds": ours.compile_seconds, "rays_sha256": digest,
            "primary_rays": int(primary.size), "shadow_rays": int(shadow.size), "kinds": {}}
    embree = None
    if use_embree:
        embree = EmbreeTracer(scene.triangles)
        info["embree_build_seconds"] = embree.build_seconds
    for kind, rays, batch in (("primary", primary, pb), ("shadow", shadow, sb)):
        fns = {"ours": lambda: (ours.closest if kind == "primary" else ours.occluded)(batch)}
        if embree is not None:
            eb = embree.prepare(rays)
            fns["embree"] = lambda: (embree.closest if kind == "primary" else embree.occluded)(eb)
        timing = interleaved(fns, repeats)
        n = rays.size
        o = timing["ours"]
        kernel = median([r[-1] for r in o["results"]])
        wall = median(o["wall"])
        k = {"rays": int(n), "ours_kernel_seconds": kernel, "ours_wall_seconds": wall,
             "ours_cpu_seconds": median(o["cpu"]),
             "ours_rays_per_second": n / kernel, "ours_wall_rays_per_second": n / wall,
             "ours_rays_per_second_per_thread": n / kernel / ours.compute_units}
        if embree is not None:
            e = timing["embree"]
            e_wall = median(e["wall"])
            k.update({"embree_seconds": e_wall, "embree_cpu_seconds": median(e["cpu"]),
                      "embree_rays_per_second": n / e_wall,
                      "ratio_per_thread": (n / kernel / ours.compute_units) / (n / e_wall),
                      # Rays per CPU-second (every thread of the process), robust to other
                      # work taking the cores: ours counts PoCL's threads and the host's.
                      "ratio_cpu": median(e["cpu"]) / max(median(o["cpu"]), 1e-9),
                      "ratio_wall_per_thread": (n / wall / ours.compute_units) / (n / e_wall)})
            out, e_out = o["results"][-1], e["results"][-1]
            if kind == "primary":
                k["agreement"] = closest_agreement(out[0], out[1], *e_out)
            else:
                k["agreement"] = occluded_agreement(out[0], e_out)
        info["kinds"][kind] = k
    return info


def bench_scene_one_thread(name: str, quick: bool, repeats: int, use_embree: bool) -> dict:
    """bench_scene in a subprocess whose PoCL has one thread and one compute unit: ours and
    Embree both on one thread, no division needed."""
    env = dict(os.environ, POCL_MAX_PTHREAD_COUNT="1", POCL_CPU_MAX_CU_NUM="1")
    cmd = [sys.executable, __file__, "--worker", name, "--repeats", str(repeats)]
    cmd += (["--quick"] if quick else []) + ([] if use_embree else ["--no-embree"])
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800)
    if p.returncode != 0:
        raise RuntimeError(f"one-thread worker failed: {p.stderr.strip().splitlines()[-1:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def make_scene(name: str, quick: bool):
    s = sizes(quick)
    if name == "cornell-36":
        return load_cornell(s["width"], s["height"])
    if name == "mesh-100k":
        return mesh_scene(100_000, s["width"], s["height"])
    raise ValueError(f"unknown scene {name!r} (cornell-36, mesh-100k)")


def _row(name: str, info: dict, kind: str, one: dict | None) -> dict:
    k = info["kinds"][kind]
    row = {"scene": name, "triangles": info["triangles"], "SAH cost": info["bvh_sah_cost"],
           "rays": f"{kind} ({'closest' if kind == 'primary' else 'any'} hit)",
           "count": k["rays"],
           "ours M/s (kernel)": k["ours_rays_per_second"] / 1e6,
           f"ours M/s per thread (÷{info['compute_units']})": k["ours_rays_per_second_per_thread"] / 1e6}
    if one is not None:
        row["ours M/s (1 thread)"] = one["kinds"][kind]["ours_rays_per_second"] / 1e6
    if "embree_rays_per_second" in k:
        row["Embree M/s (1 thread)"] = k["embree_rays_per_second"] / 1e6
        row[f"ratio per thread (÷{info['compute_units']})"] = k["ratio_per_thread"]
        if one is not None and "ratio_per_thread" in one["kinds"][kind]:
            row["ratio (1 thread each)"] = one["kinds"][kind]["ratio_per_thread"]
            row["ratio by CPU s (1 thread each)"] = one["kinds"][kind]["ratio_cpu"]
        row["agree %"] = 100 * k["agreement"]["hit_miss_agree"]
    return row


def run(quick: bool = False, scenes=("cornell-36", "mesh-100k"), repeats: int | None = None,
        device: str | None = None, use_embree: bool = True, one_thread: bool = True) -> dict:
    """Both batches of every scene: PoCL on all compute units beside Embree in this process,
    and (one_thread) PoCL on one thread beside Embree in a subprocess."""
    s = sizes(quick)
    repeats = repeats or s["repeats"]
    unavailable = []
    reason = embree_unavailable() if use_embree else "Embree: not asked for"
    if reason:
        unavailable.append(reason)
    results, singles, rows = [], [], []
    for name in scenes:
        info = bench_scene(name, make_scene(name, quick), s["spp"], repeats, reason is None,
                           device)
        one = None
        if one_thread and device is None:
            one = bench_scene_one_thread(name, quick, repeats, reason is None)
            singles.append(one)
        results.append(info)
        rows += [_row(name, info, kind, one) for kind in info["kinds"]]
    notes = [f"Each figure is the median of {repeats} runs after a warm-up, ours and Embree "
             f"timed turn about; {s['width']}x{s['height']} pixels, {s['spp']} camera ray(s) "
             "per pixel; shadow rays from our primary hits to uniform points on uniformly "
             "chosen lights. Ours is timed by its kernel (OpenCL profiling), Embree by the "
             "wall time of its python binding's call (which copies each ray in and out: a "
             "conservative figure for Embree)."]
    if results:
        cu = results[0]["compute_units"]
        ks = [k for info in results for k in info["kinds"].values() if "embree_seconds" in k]
        threads = (f"{sum(k['embree_cpu_seconds'] for k in ks) / sum(k['embree_seconds'] for k in ks):.2f}"
                   if ks else "—")
        notes.append(f"Ours: {results[0]['device']}, {cu} compute units; 'per thread (÷{cu})' "
                     f"= the kernel rate on every compute unit / {cu} (when other work holds a "
                     f"core, this understates a thread); '1 thread' = a separate process with "
                     f"PoCL held to one thread and one compute unit (POCL_MAX_PTHREAD_COUNT=1, "
                     f"POCL_CPU_MAX_CU_NUM=1), beside Embree again in that process. Embree: "
                     f"embreex, one ray at a time from one thread (process CPU / wall time "
                     f"{threads}: below 1, other work took its core part of the time). 'ratio "
                     f"by CPU s' compares rays per CPU-second of the whole process (ours: "
                     f"PoCL's thread and the host's), which other work on the machine does not "
                     f"dilute.")
    for info, one in zip(results, singles or [None] * len(results)):
        if one is not None and one["rays_sha256"] != info["rays_sha256"]:
            notes.append(f"{info['scene']}: the one-thread process traced different rays "
                         f"(hash {one['rays_sha256']} vs {info['rays_sha256']})")
    ok, worst = True, []
    for info in results + singles:
        for kind, k in info["kinds"].items():
            a = k.get("agreement")
            if a is not None:
                worst.append(a["hit_miss_agree"])
                ok = ok and a["hit_miss_agree"] >= AGREEMENT_TARGET
    for info in results:
        notes.append(f"{info['scene']}: BVH of {info['bvh_nodes']:,} nodes, depth "
                     f"{info['bvh_depth']}, SAH cost {info['bvh_sah_cost']:.2f} (traversal 1, "
                     f"triangle 1), built in {info['bvh_build_seconds']:.2f} s"
                     + (f"; Embree's build {info['embree_build_seconds']:.2f} s"
                        if "embree_build_seconds" in info else ""))
        for kind, k in info["kinds"].items():
            a = k.get("agreement")
            if a is None:
                continue
            if kind == "primary":
                notes.append(f"{info['scene']} primary: hit/miss agree {100 * a['hit_miss_agree']:.3f} %, "
                             f"same triangle {100 * a['same_triangle']:.3f} %, t relative error "
                             f"median {a['t_rel_err_median']:.1e}, 99.9th percentile "
                             f"{a['t_rel_err_p999']:.1e}")
            else:
                notes.append(f"{info['scene']} shadow: occluded/free agree "
                             f"{100 * a['hit_miss_agree']:.3f} % ({a['occluded']:,} of "
                             f"{a['rays']:,} occluded by ours)")
    for row in rows:
        if row["rays"].startswith("shadow") and "Embree M/s (1 thread)" in row:
            r = row.get("ratio (1 thread each)", next(v for c, v in row.items()
                                                     if c.startswith("ratio per thread")))
            notes.append(f"{row['scene']} shadow rays per thread, ours / Embree: {r:.3f} "
                         f"(target >= {TARGET_SHADOW_RATIO}: "
                         f"{'met' if r >= TARGET_SHADOW_RATIO else 'not met'})")
    if worst:
        notes.append(f"agreement on hit/miss >= {100 * AGREEMENT_TARGET:.1f} % for every batch: "
                     f"{'yes' if ok else 'NO'} (worst {100 * min(worst):.3f} %)")
    return section("Ray throughput (ours vs Embree, same rays, same triangles)", rows, notes,
                   unavailable, scenes=results, one_thread=singles, agreement_ok=ok,
                   machine=machine())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small ray batches, 3 repeats")
    ap.add_argument("--repeats", type=int)
    ap.add_argument("--scenes", default="cornell-36,mesh-100k")
    ap.add_argument("--device", help="OpenCL device substring (no one-thread run then)")
    ap.add_argument("--no-embree", action="store_true")
    ap.add_argument("--no-one-thread", action="store_true",
                    help="skip the run with PoCL held to one thread")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:   # one scene, this process's PoCL as the environment set it
        s = sizes(args.quick)
        info = bench_scene(args.worker, make_scene(args.worker, args.quick), s["spp"],
                           args.repeats or s["repeats"],
                           not args.no_embree and embree_unavailable() is None)
        print(json.dumps(info))
        return 0
    res = run(args.quick, tuple(args.scenes.split(",")), args.repeats, args.device,
              not args.no_embree, not args.no_one_thread)
    print(section_markdown(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0 if res["agreement_ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
