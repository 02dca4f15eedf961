"""Render peers: samples per second and equal-time quality of our `direct` integrator
beside Mitsuba 3 (llvm_ad_rgb, `direct`), Cycles (PyPI bpy, CPU, max bounces 0) and, in a
full run, LuxCore (PyPI pyluxcore, PATHCPU, path depth 1), on cornell-36 and a generated
1,000-light scene (four decades of power, a fifth of the lights enclosed), in one run.

    python benchmarks/peers_render.py [--quick] [-o DIR] [--peer-python PATH]

1. Samples per second: a fixed spp per scene, each configuration warmed up once, then the
   timed renders interleaved (ours, Mitsuba, Cycles, ours, ...) so machine load falls on
   all alike; the median wall time of a render call (ours: render(); Mitsuba: mi.render
   and the copy to numpy; Cycles: bpy.ops.render.render with persistent data; LuxCore:
   its render-engine time, the DLS cache built once by the warm-up and loaded after).
2. Equal-time quality: each of our best estimator (the most efficient at the fixed spp:
   1 / (relMSE x seconds), its relMSE from two repeats' difference), Mitsuba 3 with
   emitters weighted by power, Cycles with its light tree and LuxCore with its DLS cache
   renders at 1, 2, 4, ... spp (a fresh render each, timed as above)
   until it passes both the horizon (10 s; 2 s with --quick) and relMSE 0.01; relMSE is
   against ONE shared reference per scene, rendered for 120 s (10 s quick) with other
   seeds by the most efficient peer configuration of step 1 (a renderer other than ours,
   so that a bias of ours shows as our floor); time to 0.01 and relMSE at the horizon are read off the log-log curve
   (manylights.analysis.metrics.time_to_target_detail; never extrapolated). The
   reference is cached in the output folder (reused by later runs into the same folder,
   quick ones included, while the scene and the reference renderer are unchanged).
   Each renderer's agreement with the reference is checked: its last render and a second
   one of the same spp with another seed give its own noise, relMSE(last, ref) minus that
   noise and the reference's own expected relMSE is the renderer's bias floor.

Conventions for every renderer: box pixel filter of one pixel, linear float output, no
denoising, no adaptive sampling, the scene's camera and film, emitters visible (Mitsuba's
hide_emitters lets camera rays pass through emitters, ours stops on their black surface,
so hiding them would differ by convention). Peers run in subprocesses under the Python
that has them installed (default /work/bench-venv/bin/python; see peers/protocol.py): a
peer that fails is listed under `unavailable` and the rest goes on.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_common import machine, median, section, section_markdown  # noqa: E402
from peers.conversion import CYCLES_RADIANCE_PER_STRENGTH, calibration_xml  # noqa: E402
from peers.cycles_peer import CyclesPeer  # noqa: E402
from peers.luxcore_peer import LuxCorePeer  # noqa: E402
from peers.mitsuba_peer import MitsubaPeer  # noqa: E402
from peers.protocol import PeerError  # noqa: E402
from peers.quality import agreement, error_at  # noqa: E402
from render_speed import find_libllvm  # noqa: E402

from manylights.analysis.metrics import expected_relmse, relmse, time_to_target_detail  # noqa: E402
from manylights.scene.generate import ManyLightsSpec, many_lights_xml  # noqa: E402
from manylights.renderer.options import RenderOptions  # noqa: E402
from manylights.renderer.passes import DeviceScene, Renderer  # noqa: E402
from manylights.renderer.loop import render  # noqa: E402
from manylights.scene.mitsuba_xml import load_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PEER_PYTHON = "/work/bench-venv/bin/python"
TARGET = 0.01
MAX_CURVE_SPP = 1 << 16
# The peer configurations measured for equal-time quality (the issue's "best peer
# configurations"): Mitsuba 3 with power-weighted emitters, Cycles with its light tree,
# LuxCore with its DLS cache.
QUALITY_PEERS = ("mitsuba-power", "cycles-tree", "luxcore-dlscache")
OUR_ESTIMATORS = {
    "uniform": RenderOptions("uniform"),
    "power": RenderOptions("power"),
    "tree": RenderOptions("tree"),
    "ris": RenderOptions("ris", ris_source="power", candidates=8),
}
MANY_SPEC = ManyLightsSpec(lights=1000, decades=4.0, occluded=0.2, seed=0, width=128, height=96)


# --- settings --------------------------------------------------------------------------------

def settings(quick: bool) -> dict:
    return {
        "quick": quick,
        "repeats": 3 if quick else 5,
        "throughput_spp": {"cornell-36": 4 if quick else 16, "many-1000": 8 if quick else 32},
        "horizon_s": 2.0 if quick else 10.0,
        # A curve stops before a render that would take longer than this (doubling).
        "max_render_s": 6.0 if quick else 30.0,
        "reference_s": 10.0 if quick else 120.0,
        "calibration_spp": 256 if quick else 1024,
    }


# --- our renderer ----------------------------------------------------------------------------

class Ours:
    """Our renderer in this process, one Renderer per estimator, sharing device buffers."""

    def __init__(self, scene_path: Path):
        self.scene = load_scene(scene_path)
        self.scene.hide_emitters = False
        self.device_scene = DeviceScene(self.scene)
        self.renderers = {}

    def renderer(self, name: str) -> Renderer:
        if name not in self.renderers:
            self.renderers[name] = Renderer(self.scene, OUR_ESTIMATORS[name],
                                            device_scene=self.device_scene)
            render(self.scene, spp=1, seed=7, renderer=self.renderers[name])  # warm-up
        return self.renderers[name]

    def render(self, name: str, spp: int, seed: int):
        t0 = time.perf_counter()
        res = render(self.scene, spp=spp, seed=seed, renderer=self.renderer(name))
        seconds = time.perf_counter() - t0
        if res.metadata["nonfinite_samples"]:
            raise RuntimeError(f"{name}: {res.metadata['nonfinite_samples']} non-finite samples")
        return seconds, res


# --- peers -----------------------------------------------------------------------------------

class PeerConfig:
    """One peer configuration on one scene, in a process of its own (two configurations of
    one peer in one process would pay a scene reload or a light-tree rebuild between
    interleaved renders): start, load, warm up, then render(spp, seed)."""

    def __init__(self, label: str, renderer: str, config: str, start, load, render_fn):
        self.label, self.renderer, self.config = label, renderer, config
        self._start, self._load, self._render = start, load, render_fn
        self.process = None
        self.info = None
        self.failed = None

    def ensure_ready(self) -> bool:
        if self.process is None and self.failed is None:
            try:
                self.process = self._start()
                self.info = {**self.process.info, **self._load(self.process)}
                self._render(self.process, 1, 12345, None)   # warm-up: JIT, scene sync
            except PeerError as e:
                self.failed = str(e)
                self.close()
        return self.failed is None

    def render(self, spp: int, seed: int, out: str | None = None) -> float:
        return float(self._render(self.process, spp, seed, out)["seconds"])

    def render_image(self, spp: int, seed: int, tmp: Path) -> tuple[float, np.ndarray]:
        path = tmp / f"{self.label}.npy"
        seconds = self.render(spp, seed, str(path))
        return seconds, np.load(path).astype(np.float64)

    def close(self):
        if self.process is not None:
            self.process.close()
            self.process = None


def peer_configs(python: str, scene_path: Path, threads: int, luxcore: bool) -> list[PeerConfig]:
    """Mitsuba (emitters uniform and weighted by power), Cycles (light tree on, off) and,
    if `luxcore`, LuxCore (DLS cache, log power)."""
    env = dict(os.environ)
    libllvm = find_libllvm()
    if libllvm:
        env["DRJIT_LIBLLVM_PATH"] = libllvm
    out = []
    for weighting in ("uniform", "power"):
        out.append(PeerConfig(
            f"mitsuba-{weighting}", "Mitsuba 3",
            "llvm_ad_rgb, direct, emitters " + ("weighted by power" if weighting == "power" else "uniform"),
            lambda: MitsubaPeer(python, env=env),
            lambda p, w=weighting: p.load(scene_path, "llvm_ad_rgb", w, False),
            lambda p, spp, seed, out: p.render(spp, seed, out)))
    for tree in (True, False):
        out.append(PeerConfig(
            f"cycles-{'tree' if tree else 'notree'}", "Cycles",
            f"CPU, max bounces 0, light tree {'on' if tree else 'off'}",
            lambda: CyclesPeer(python),
            lambda p: p.load(scene_path, False, threads),
            lambda p, spp, seed, out, t=tree: p.render(spp, seed, t, out)))
    if luxcore:
        for strategy in ("DLS_CACHE", "LOG_POWER"):
            out.append(PeerConfig(
                f"luxcore-{strategy.lower().replace('_', '')}", "LuxCore",
                f"PATHCPU, depth 1, {strategy}",
                lambda: LuxCorePeer(python),
                lambda p, st=strategy: p.load(scene_path, threads, st),
                lambda p, spp, seed, out: p.render(spp, seed, out)))
    return out


def calibrate(python: str, out: Path, threads: int, spp: int, luxcore: bool, log) -> dict:
    """Each peer's image of the calibration scene over ours (mean pixel value): Cycles'
    (and LuxCore's) emission units, radiance per unit Emission strength (gain), when they
    render with strength = radiance, and a check that Mitsuba reads the file as we do."""
    path = out / "calibration.xml"
    path.write_text(calibration_xml())
    ours = Ours(path)
    _, res = ours.render("uniform", spp, seed=1)
    mean_ours = float(res.mean.mean())
    result = {"ours_mean": mean_ours}
    tmp = Path(tempfile.mkdtemp(prefix="peers-calibration-"))
    env = dict(os.environ)
    if find_libllvm():
        env["DRJIT_LIBLLVM_PATH"] = find_libllvm()
    peers = [("cycles", lambda: CyclesPeer(python),
              lambda p: p.load(path, False, threads, radiance_per_strength=1.0),
              lambda p, f: p.render(spp, 1, True, f)),
             ("mitsuba", lambda: MitsubaPeer(python, env=env),
              lambda p: p.load(path, "llvm_ad_rgb", "uniform", False),
              lambda p, f: p.render(spp, 1, f))]
    if luxcore:
        peers.append(("luxcore", lambda: LuxCorePeer(python),
                      lambda p: p.load(path, threads, "LOG_POWER", radiance_per_gain=1.0),
                      lambda p, f: p.render(spp, 1, f)))
    for label, start, load, rend in peers:
        try:
            p = start()
            try:
                load(p)
                rend(p, str(tmp / f"{label}.npy"))
            finally:
                p.close()
            img = np.load(tmp / f"{label}.npy").astype(np.float64)
            result[f"{label}_over_ours"] = float(img.mean() / mean_ours)
            log(f"  calibration: {label} / ours = {result[f'{label}_over_ours']:.4f}")
        except PeerError as e:
            result[f"{label}_error"] = str(e)
    return result


# --- scenes ----------------------------------------------------------------------------------

def prepare_scenes(out: Path) -> dict[str, Path]:
    many = out / "many-1000.xml"
    text = many_lights_xml(MANY_SPEC)
    if not many.exists() or many.read_text() != text:
        many.write_text(text)
    return {"cornell-36": ROOT / "scenes" / "cornell-36.xml", "many-1000": many}


def _sources_digest() -> str:
    """A digest of our kernels and host code, so a cached reference is not reused after
    either changes."""
    h = hashlib.blake2b(digest_size=8)
    for d in ("cl", "driver"):
        for p in sorted((ROOT / d).rglob("*")):
            if p.suffix in (".cl", ".py"):
                h.update(p.read_bytes())
    return h.hexdigest()


def reference(render_one, label: str, version: str, scene_path: Path, seconds_per_spp: float,
              budget_s: float, cache: Path, chunk: int = 1024) -> dict:
    """The shared reference: about budget_s seconds of `render_one(spp, seed)` -> (seconds,
    image), in renders of at most `chunk` spp with seeds of their own, as two halves A and
    B: the reference is (A + B) / 2 and its
    per-pixel variance (A - B)^2 / 4, whose mean relative value is its expected relMSE.
    Cached in `cache` under a key of the scene text, renderer and its version."""
    spp = max(2, int(budget_s / seconds_per_spp))
    spp = 1 << int(round(math.log2(spp)))   # a power of two: cache hits across runs
    key = hashlib.blake2b((scene_path.read_text() + label + version).encode(),
                          digest_size=8).hexdigest()
    # A cached reference of at least half the wanted spp is reused (the budget is in
    # seconds, and the spp it buys varies with the machine's load).
    cached = sorted((int(p.name.split("-")[-2]), p)
                    for p in cache.glob(f"reference-{scene_path.stem}-{label}-*-{key}.npz"))
    if cached and cached[-1][0] >= spp // 2:
        z = np.load(cached[-1][1])
        return {"mean": z["mean"], "variance": z["variance"], "spp": cached[-1][0],
                "renderer": label, "seconds": float(z["seconds"]), "cached": True}
    path = cache / f"reference-{scene_path.stem}-{label}-{spp}-{key}.npz"
    halves, seconds = [], 0.0
    for half in range(2):
        acc, done = None, 0
        while done < spp // 2:
            k = min(chunk, spp // 2 - done)
            t, img = render_one(k, 1_000_003 + 7919 * half + done)
            seconds += t
            acc = img * k if acc is None else acc + img * k
            done += k
        halves.append(acc / done)
    mean = (halves[0] + halves[1]) / 2
    variance = (halves[0] - halves[1]) ** 2 / 4
    np.savez(path, mean=mean, variance=variance, seconds=seconds)
    return {"mean": mean, "variance": variance, "spp": spp, "renderer": label,
            "seconds": seconds, "cached": False}


# --- measurements ----------------------------------------------------------------------------

def pair_noise(a: np.ndarray, b: np.ndarray) -> float:
    """The relMSE of one of two independent renders a, b of one image, from their
    difference: mean((a - b)^2 / (m^2 + eps)) / 2 with m = (a + b) / 2."""
    m = (a + b) / 2
    return float(np.mean((a - b) ** 2 / (m * m + 1e-2))) / 2.0


def throughput(ours: Ours, configs: list[PeerConfig], spp: int, repeats: int, tmp: Path,
               log) -> dict:
    """Median wall seconds of a render of `spp` per configuration, the repeats interleaved
    across configurations; and each configuration's efficiency 1 / (relMSE x seconds), its
    relMSE from the last two repeats' images (pair_noise: no reference needed)."""
    times = {f"ours-{n}": [] for n in OUR_ESTIMATORS}
    live = [c for c in configs if c.ensure_ready()]
    for c in live:
        times[c.label] = []
    for name in OUR_ESTIMATORS:
        ours.renderer(name)
    images = {}
    for rep in range(repeats):
        for name in OUR_ESTIMATORS:
            seconds, res = ours.render(name, spp, seed=100 + rep)
            times[f"ours-{name}"].append(seconds)
            images.setdefault(f"ours-{name}", []).append(res.mean)
        for c in live:
            if c.failed:
                continue
            try:
                seconds, img = c.render_image(spp, 100 + rep, tmp)
                times[c.label].append(seconds)
                images.setdefault(c.label, []).append(img)
            except PeerError as e:
                c.failed = str(e)
        log(f"    repeat {rep + 1}/{repeats}: " + ", ".join(
            f"{k} {v[-1]:.2f} s" for k, v in times.items() if v))
    med = {k: median(v) for k, v in times.items() if v}
    eff = {k: 1.0 / (pair_noise(v[-1], v[-2]) * med[k]) for k, v in images.items()
           if len(v) >= 2 and k in med}
    return {"median_s": med, "all_s": times, "efficiency": eff}


def curve(render_one, ref: np.ndarray, horizon: float, max_render: float, log, label: str) -> dict:
    """relMSE against `ref` at 1, 2, 4, ... spp (a fresh render each) until the render
    time passes the horizon with relMSE at most the target, or the next render (about
    twice the last) would take longer than max_render; render_one(spp, seed) returns
    (seconds, image)."""
    points = []
    spp, previous = 1, None
    while True:
        seconds, img = render_one(spp, 2000 + spp)
        e = relmse(img, ref)
        points.append({"spp": spp, "seconds": seconds, "relmse": e})
        last = img
        log(f"    {label}: {spp} spp, {seconds:.2f} s, relMSE {e:.3g}")
        if len(points) > 1 and np.array_equal(img, previous):
            raise RuntimeError(f"{label}: renders of {spp // 2} and {spp} spp are identical")
        previous = img
        if (seconds >= horizon and e <= TARGET) or 2 * seconds > max_render or spp >= MAX_CURVE_SPP:
            break
        spp *= 2
    t = [p["seconds"] for p in points]
    errs = [p["relmse"] for p in points]
    ttt = time_to_target_detail(t, errs, TARGET)
    return {"points": points, "time_to_target": ttt.seconds, "time_to_target_how": ttt.how,
            "relmse_at_horizon": error_at(t, errs, horizon), "last": last, "last_spp": spp}


# --- one scene ---------------------------------------------------------------------------------

def measure_scene(name: str, path: Path, st: dict, python: str, out: Path, log) -> dict:
    threads = os.cpu_count() or 1
    ours = Ours(path)
    w, h = ours.scene.sensor.width, ours.scene.sensor.height
    spp = st["throughput_spp"][name]
    configs = peer_configs(python, path, threads, luxcore=not st["quick"])
    tmp = Path(tempfile.mkdtemp(prefix=f"peers-{name}-"))
    result = {"scene": name, "width": w, "height": h, "lights": len(ours.scene.lights),
              "throughput_spp": spp}
    try:
        log(f"  {name}: samples per second at {spp} spp, {st['repeats']} interleaved repeats")
        tp = throughput(ours, configs, spp, st["repeats"], tmp, log)
        result["throughput"] = tp
        result["peer_info"] = {c.label: c.info for c in configs if c.info}
        result["unavailable"] = {c.label: c.failed for c in configs if c.failed}
        eff = tp["efficiency"]
        best = max((n for n in OUR_ESTIMATORS if f"ours-{n}" in eff), key=lambda n: eff[f"ours-{n}"])
        result["best_estimator"] = best
        log(f"  {name}: efficiency at {spp} spp (1 / (relMSE s)): "
            + ", ".join(f"{k} {v:.3g}" for k, v in eff.items()) + f"; our best: {best}")

        def ours_one(n, s):
            seconds, res = ours.render(best, n, s)
            return seconds, res.mean

        # The reference renderer: the most efficient peer configuration of the pilot (a
        # renderer other than ours, so that a bias of ours shows as our floor rather than
        # as everyone else's), else our best estimator.
        by_label = {c.label: c for c in configs}
        peers_eff = {k: v for k, v in eff.items() if k in by_label and not by_label[k].failed}
        if peers_eff:
            ref_label = max(peers_eff, key=peers_eff.get)
            rc = by_label[ref_label]
            ref_fn = lambda n, s, rc=rc: rc.render_image(n, s, tmp)  # noqa: E731
            ref_version = f"{rc.info.get('renderer')} {rc.config}"
        else:
            ref_label, ref_fn, ref_version = f"ours-{best}", ours_one, _sources_digest()
        per_spp = tp["median_s"][ref_label] / spp
        ref = reference(ref_fn, ref_label, ref_version, path, per_spp, st["reference_s"], out,
                        chunk=1024)
        result["reference"] = {"renderer": ref_label, "spp": ref["spp"], "seconds": ref["seconds"],
                               "cached": ref["cached"],
                               "expected_relmse": expected_relmse(ref["variance"], ref["mean"])}
        took = "cached" if ref["cached"] else f"{ref['seconds']:.0f} s"
        log(f"  {name}: reference {ref_label} {ref['spp']} spp ({took}), "
            f"expected relMSE {result['reference']['expected_relmse']:.2e}")

        entrants = [(f"ours-{best}", ours_one)]
        for c in configs:
            if c.label in QUALITY_PEERS and not c.failed:
                entrants.append((c.label, lambda n, s, c=c: c.render_image(n, s, tmp)))
        quality = {}
        for label, fn in entrants:
            try:
                cv = curve(fn, ref["mean"], st["horizon_s"], st["max_render_s"], log, label)
                _, second = fn(cv["last_spp"], 9_000_001)
                cv["agreement"] = agreement(cv.pop("last"), second, ref)
                quality[label] = cv
            except (PeerError, RuntimeError) as e:
                result["unavailable"][label] = str(e)
        result["quality"] = quality
    finally:
        for c in configs:
            c.close()
    return result


# --- report ----------------------------------------------------------------------------------

def rows_for(scene: dict, horizon: float) -> list[dict]:
    w, h, spp = scene["width"], scene["height"], scene["throughput_spp"]
    med = scene["throughput"]["median_s"]
    base = med.get("ours-uniform")
    labels = {f"ours-{n}": ("manylights", f"direct, {n}" + (" (8 candidates, power)" if n == "ris" else ""))
              for n in OUR_ESTIMATORS}
    for label, info in scene.get("peer_info", {}).items():
        renderer, config = {"mitsuba-uniform": ("Mitsuba 3", "llvm_ad_rgb, direct, emitters uniform"),
                            "mitsuba-power": ("Mitsuba 3", "llvm_ad_rgb, direct, emitters by power"),
                            "cycles-tree": ("Cycles", "CPU, 0 bounces, light tree"),
                            "cycles-notree": ("Cycles", "CPU, 0 bounces, no light tree"),
                            "luxcore-dlscache": ("LuxCore", "PATHCPU, depth 1, DLS cache"),
                            "luxcore-logpower": ("LuxCore", "PATHCPU, depth 1, log power")}[label]
        labels[label] = (info.get("renderer", renderer), config)
    rows = []
    for label, (renderer, config) in labels.items():
        if label not in med:
            continue
        q = scene.get("quality", {}).get(label)
        rows.append({
            "scene": scene["scene"], "renderer": renderer, "configuration": config,
            "M samples/s": w * h * spp / med[label] / 1e6,
            "vs ours uniform": base / med[label] if base else None,
            f"s to relMSE {TARGET}": q["time_to_target"] if q else None,
            f"relMSE at {horizon:g} s": q["relmse_at_horizon"] if q else None,
            "bias floor": q["agreement"]["bias_floor"] if q else None,
        })
    return rows


def target_notes(scenes: dict) -> list[str]:
    notes = []
    c = scenes.get("cornell-36")
    if c and "mitsuba-uniform" in c["throughput"]["median_s"]:
        med = c["throughput"]["median_s"]
        r = med["mitsuba-uniform"] / med["ours-uniform"]
        notes.append(f"target: cornell-36 direct/uniform samples/s ours / Mitsuba 3 = {r:.3f} "
                     f"(target >= 0.5): {'met' if r >= 0.5 else 'NOT met'}")
    m = scenes.get("many-1000")
    if m and m.get("quality"):
        q = m["quality"]
        ours_label = f"ours-{m['best_estimator']}"
        t_ours = q.get(ours_label, {}).get("time_to_target")
        peers = {k: v["time_to_target"] for k, v in q.items()
                 if not k.startswith("ours-") and v["time_to_target"]}
        if t_ours and peers:
            best_peer = min(peers, key=peers.get)
            r = t_ours / peers[best_peer]
            a = q[ours_label]["agreement"]
            caveat = ""
            if a["bias_floor"] > 0.1 * TARGET:
                caveat = (f"; but our image is biased (floor {a['bias_floor']:.2e}, mean "
                          f"{a['mean_ratio'][1]:.3f} of the reference's): the target is reached "
                          "early only because it lies above that floor")
            notes.append(f"target: many-1000, time to relMSE {TARGET}: ours ({m['best_estimator']}) "
                         f"{t_ours:.3g} s, best peer {best_peer} {peers[best_peer]:.3g} s, ratio "
                         f"{r:.3f} (target <= 0.5): {'met' if r <= 0.5 else 'NOT met'}{caveat}")
        elif t_ours is None:
            notes.append(f"target: many-1000: our best estimator did not reach relMSE {TARGET} "
                         "within the measured curve")
    return notes


def run(quick: bool, out_dir: str | os.PathLike | None = None, python: str | None = None,
        log=print) -> dict:
    st = settings(quick)
    out = Path(out_dir or (ROOT / "out" / "bench-peers"))
    out.mkdir(parents=True, exist_ok=True)
    python = python or os.environ.get("MANYLIGHTS_PEER_PYTHON", DEFAULT_PEER_PYTHON)
    t0 = time.perf_counter()
    m0 = machine()
    unavailable = []
    if not Path(python).exists():
        unavailable.append(f"Mitsuba 3 and Cycles: no peer Python at {python} (python3 -m venv "
                           "/work/bench-venv && /work/bench-venv/bin/pip install -e . mitsuba bpy; "
                           "or set MANYLIGHTS_PEER_PYTHON)")
    cal = (calibrate(python, out, os.cpu_count() or 1, st["calibration_spp"], not quick, log)
           if not unavailable else {})
    scenes = {}
    for name, path in prepare_scenes(out).items():
        scenes[name] = measure_scene(name, path, st, python, out, log)
        for label, why in scenes[name].get("unavailable", {}).items():
            unavailable.append(f"{name}, {label}: {why}")
    rows = [r for s in scenes.values() for r in rows_for(s, st["horizon_s"])]
    import manylights
    notes = [
        f"manylights {manylights.__version__} from {Path(manylights.__file__).parent}, "
        f"repository at {_git_head()}",
        f"machine: {m0['host']}, {m0['cpus']} cores; load average {m0['load_average']} at the start, "
        f"{machine()['load_average']} at the end; {time.perf_counter() - t0:.0f} s in all",
        "samples/s: wall time of one render call, median of "
        f"{st['repeats']} interleaved repeats after a warm-up; spp "
        + ", ".join(f"{k} {v}" for k, v in st["throughput_spp"].items())
        + "; every renderer on all cores (PoCL, Dr.Jit LLVM, Cycles threads = cores)",
        f"quality: relMSE against one reference per scene (the peer configuration most efficient "
        "in the samples/s pilot, else our best estimator; other seeds than the curves'); "
        f"renders of 1, 2, 4, ... spp, each timed alone; time to {TARGET} interpolated on the "
        "log-log curve, never extrapolated; bias floor = relMSE(longest render, reference) "
        "- its own noise (two seeds) - the reference's expected relMSE",
    ]
    for name, s in scenes.items():
        if "reference" in s:
            ref = s["reference"]
            notes.append(f"{name}: reference {ref['renderer']} at {ref['spp']} spp, expected "
                         f"relMSE {ref['expected_relmse']:.2e}" + (" (cached)" if ref["cached"] else ""))
        for label, q in s.get("quality", {}).items():
            a = q["agreement"]
            notes.append(f"{name}, {label}: longest render {q['points'][-1]['spp']} spp, relMSE vs "
                         f"reference {a['relmse_vs_ref']:.2e} = own noise {a['own_noise']:.2e} + "
                         f"reference {a['reference_noise']:.2e} + floor {a['bias_floor']:.2e}; "
                         "mean / reference's mean per channel "
                         + " ".join(f"{x:.4f}" for x in a["mean_ratio"]))
    if cal:
        notes.append("emission units: on the calibration scene (one 0.5 m light 2 m over a white "
                     "plane), with Emission strength = our radiance, Cycles / ours = "
                     + (f"{cal['cycles_over_ours']:.4f}" if "cycles_over_ours" in cal else "—")
                     + f" (the conversion uses {CYCLES_RADIANCE_PER_STRENGTH:g} radiance per unit "
                     "strength); Mitsuba 3 / ours = "
                     + (f"{cal['mitsuba_over_ours']:.4f}" if "mitsuba_over_ours" in cal else "—")
                     + ("" if quick else "; LuxCore (emission gain = radiance) / ours = "
                        + (f"{cal['luxcore_over_ours']:.4f}" if "luxcore_over_ours" in cal else "—")))
    if quick:
        unavailable.append("LuxCore: not in --quick (its warm-up builds the DLS cache: about a "
                           "minute on many-1000)")
    notes += target_notes(scenes)
    result = section("Render peers: samples/s and equal-time quality", rows, notes, unavailable,
                     machine=m0, settings=st, calibration=cal,
                     scenes={k: _jsonable(v) for k, v in scenes.items()})
    (out / "peers_render.json").write_text(json.dumps(_jsonable(result), indent=2) + "\n")
    (out / "peers_render.md").write_text(section_markdown(result))
    return result


def _git_head() -> str:
    import subprocess
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return None   # images stay out of the JSON
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small budgets (about 3 minutes)")
    ap.add_argument("-o", "--output", default=str(ROOT / "out" / "bench-peers"))
    ap.add_argument("--peer-python", help="the Python that has mitsuba and bpy "
                    f"(default $MANYLIGHTS_PEER_PYTHON or {DEFAULT_PEER_PYTHON})")
    args = ap.parse_args(argv)
    result = run(args.quick, args.output, args.peer_python,
                 log=lambda msg: print(msg, flush=True))
    print(section_markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
