"""Render peers: time to relMSE 0.01 of our estimators beside Mitsuba 3 (llvm_ad_rgb,
`direct`, emitters weighted by power), Cycles (PyPI bpy, CPU, max bounces 0, light tree)
and LuxCore (PyPI pyluxcore, PATHCPU, path depth 1, DLS cache), every scene at its full
size, the render phase and the per-call fixed cost told apart.

    python benchmarks/peers_render.py [--quick] [--scenes NAME,...] [-o DIR] [--peer-python PATH]

Scenes: cornell-36 (256x256, 36 lights), a 1,000-light scene generated here and used by
no other benchmark (`manylights generate -n 1000 --decades 4 --occluded 0.2 --seed 1
--width 256 --height 192`: four decades of power, a fifth of the lights enclosed), a
second one with `generate`'s defaults and none enclosed (many-1000-open: `-n 1000 --seed 2
--width 256 --height 256`), scenes/rooms-1k.xml and scenes/rooms-10k.xml (256x192, 4 x 4 rooms joined by doorways:
visibility decides which lights matter). --quick: cornell-36 and the 1,000-light scene,
small budgets, no LuxCore (a smoke run, not for figures).

Renderers: ours `tree`, `ris` (8 candidates by power), `learned` and `power`, in this
process (PoCL), and each peer in a process of its own under the Python that has it
(default /work/bench-venv/bin/python; see peers/protocol.py). Every one is loaded and
warmed up once (JIT, scene sync, LuxCore's DLS cache build), then:

1. One reference per scene: Mitsuba's power-weighted render at high spp (else Cycles',
   else our `tree`: a renderer other than ours, so that a bias of ours shows), in two
   halves until its expected relMSE is at most 1/20 of the target or 7 minutes
   have passed (peers/reference.py).
2. Three rounds of 1-spp calls, every renderer in turn: the 1-spp call time (median) and
   relMSE at 1 spp (mean).
3. The sweep: 2, 4, 8, ... spp, a fresh call each, the renderers turn about at each spp,
   each until ITS OWN relMSE is below half the target (or its next call would pass the
   per-call limit). relMSE is against the reference, less the reference's own expected
   relMSE (an unbiased renderer's error adds to it).
4. Per renderer (peers/sweep.py): the fixed per-call cost and the render phase of each
   call. Ours: our own timer, kernel seconds plus `learned`'s host learning time (table
   updates, count reads), the fixed cost the rest of the call. Peers: the fixed cost is
   the 1-spp call less one sample, a sample's time the slope of wall time from 1 spp to
   the largest call, and a call's render phase its wall time less that; a peer's own
   timer (Mitsuba: Dr.Jit's kernel execution time; LuxCore: its render-engine time) is
   reported beside, not used, as it leaves out time that grows with spp. Time to relMSE
   0.01 on the log-log curve of render phase and of wall time, interpolated between
   measured points, never extrapolated; samples per second of the render phase.
5. Agreement with the reference: the last two calls (N and N/2 spp, seeds of their own)
   give the renderer's own noise (variance taken as 1 / spp), the rest of its relMSE to
   the reference beyond that and the reference's is its bias floor.

Conventions for every renderer: box pixel filter of one pixel, linear float output, no
denoising, no adaptive sampling, the scene's camera and film, emitters visible (Mitsuba's
hide_emitters lets camera rays pass through emitters, ours stops on their black surface).
A peer that fails is listed under `unavailable` and the rest goes on.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_common import machine, section, section_markdown  # noqa: E402
from peers.conversion import CYCLES_RADIANCE_PER_STRENGTH, calibration_xml  # noqa: E402
from peers.cycles_peer import CyclesPeer  # noqa: E402
from peers.luxcore_peer import LuxCorePeer  # noqa: E402
from peers.mitsuba_peer import MitsubaPeer  # noqa: E402
from peers.protocol import PeerError  # noqa: E402
from peers.quality import agreement  # noqa: E402
from peers.reference import reference  # noqa: E402
from peers.report import TARGET, ttt_cell, rows_for, target_notes  # noqa: E402
from peers.sweep import Point, fixed_cost, go_on, render_phase, time_to  # noqa: E402
from render_speed import find_libllvm  # noqa: E402

from manylights.analysis.metrics import relmse  # noqa: E402
from manylights.renderer.loop import render  # noqa: E402
from manylights.renderer.options import RenderOptions  # noqa: E402
from manylights.renderer.passes import DeviceScene, Renderer  # noqa: E402
from manylights.scene.generate import ManyLightsSpec, many_lights_xml  # noqa: E402
from manylights.scene.mitsuba_xml import load_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PEER_PYTHON = "/work/bench-venv/bin/python"
MAX_SPP = 1 << 14
WARM_UP_S = 300.0
OUR_ESTIMATORS = {
    "tree": RenderOptions("tree"),
    "ris": RenderOptions("ris", ris_source="power", candidates=8),
    "learned": RenderOptions("learned"),
    "power": RenderOptions("power"),
}
# The reference renderer, the first of these that runs.
REFERENCE_ORDER = ("mitsuba-power", "cycles-tree", "luxcore-dlscache", "ours-tree")
GENERATED = {
    "many-1000": ManyLightsSpec(lights=1000, decades=4.0, occluded=0.2, seed=1, width=256,
                                height=192),
    "many-1000-open": ManyLightsSpec(lights=1000, seed=2, width=256, height=256),
}
SCENES = ("cornell-36", "many-1000", "many-1000-open", "rooms-1k", "rooms-10k")
QUICK_SCENES = ("cornell-36", "many-1000")


def settings(quick: bool) -> dict:
    return {
        "quick": quick,
        "one_spp_rounds": 3,
        # A sweep stops before a call whose wall time (about twice the last) passes this.
        "max_call_s": 8.0 if quick else 90.0,
        # The reference's expected relMSE (subtracted from every relMSE against it) at most
        # this, or its time budget spent.
        "reference_target": TARGET / 20,
        "reference_budget_s": 30.0 if quick else 420.0,
        "calibration_spp": 256 if quick else 1024,
    }


# --- renderers ---------------------------------------------------------------------------------

class Ours:
    """Our estimators in this process, one Renderer each, sharing the device buffers."""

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
        """(wall seconds, render-phase seconds, image): the render phase is the kernels'
        time plus, for `learned`, its host-side learning (table updates and count reads)."""
        r = self.renderer(name)
        t0 = time.perf_counter()
        res = render(self.scene, spp=spp, seed=seed, renderer=r)
        wall = time.perf_counter() - t0
        m = res.metadata
        if m["nonfinite_samples"]:
            raise RuntimeError(f"{name}: {m['nonfinite_samples']} non-finite samples")
        phase = (m["kernel_seconds"] + m.get("learned_update_seconds", 0.0)
                 + m.get("learned_count_seconds", 0.0))
        return wall, phase, res.mean.astype(np.float64)


class PeerConfig:
    """One peer configuration on one scene, in a process of its own: start, load, warm up,
    then render(spp, seed) -> (wall seconds, render-phase seconds or None, image)."""

    def __init__(self, label: str, config: str, start, load, render_fn, tmp: Path):
        self.label, self.config = label, config
        self._start, self._load, self._render = start, load, render_fn
        self.tmp = tmp
        self.process = None
        self.info = None
        self.failed = None

    def ensure_ready(self) -> bool:
        if self.process is None and self.failed is None:
            try:
                self.process = self._start()
                t0 = time.perf_counter()
                self.info = {**self.process.info, **self._load(self.process)}
                # Warm-up: JIT, scene sync, LuxCore's DLS cache build (which can take many
                # minutes: past WARM_UP_S the peer counts as unavailable on that scene).
                self.process.request_timeout = WARM_UP_S
                self._render(self.process, 1, 12345, None)
                del self.process.request_timeout   # back to the class's limit per request
                self.info["load_and_warm_up_s"] = time.perf_counter() - t0
            except PeerError as e:
                self.failed = str(e)
                self.close()
        return self.failed is None

    def render(self, spp: int, seed: int):
        path = self.tmp / f"{self.label}.npy"
        reply = self._render(self.process, spp, seed, str(path))
        return (float(reply["seconds"]), reply.get("render_seconds"),
                np.load(path).astype(np.float64))

    def close(self):
        if self.process is not None:
            self.process.close()
            self.process = None


def peer_env() -> dict:
    env = dict(os.environ)
    libllvm = find_libllvm()
    if libllvm:
        env["DRJIT_LIBLLVM_PATH"] = libllvm
    return env


def peer_configs(python: str, scene_path: Path, threads: int, luxcore: bool,
                 tmp: Path) -> list[PeerConfig]:
    env = peer_env()
    out = [
        PeerConfig("mitsuba-power", "llvm_ad_rgb, direct, emitters weighted by power",
                   lambda: MitsubaPeer(python, env=env),
                   lambda p: p.load(scene_path, "llvm_ad_rgb", "power", False),
                   lambda p, spp, seed, o: p.render(spp, seed, o), tmp),
        PeerConfig("cycles-tree", "CPU, max bounces 0, light tree",
                   lambda: CyclesPeer(python),
                   lambda p: p.load(scene_path, False, threads),
                   lambda p, spp, seed, o: p.render(spp, seed, True, o), tmp),
    ]
    if luxcore:
        out.append(PeerConfig("luxcore-dlscache", "PATHCPU, path depth 1, DLS cache",
                              lambda: LuxCorePeer(python),
                              lambda p: p.load(scene_path, threads, "DLS_CACHE"),
                              lambda p, spp, seed, o: p.render(spp, seed, o), tmp))
    return out


def calibrate(python: str, out: Path, threads: int, spp: int, luxcore: bool, log) -> dict:
    """Each peer's image of the calibration scene over ours (mean pixel value): Cycles'
    (and LuxCore's) emission units, and a check that Mitsuba reads the file as we do."""
    path = out / "calibration.xml"
    path.write_text(calibration_xml())
    _, _, img = Ours(path).render("power", spp, seed=1)
    mean_ours = float(img.mean())
    result = {"ours_mean": mean_ours}
    tmp = Path(tempfile.mkdtemp(prefix="peers-calibration-"))
    env = peer_env()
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

def prepare_scenes(out: Path, names) -> dict[str, Path]:
    scenes = {}
    for name in names:
        if name in GENERATED:
            path = out / f"{name}.xml"
            text = many_lights_xml(GENERATED[name])
            if not path.exists() or path.read_text() != text:
                path.write_text(text)
        else:
            path = ROOT / "scenes" / f"{name}.xml"
        scenes[name] = path
    return scenes


def _sources_digest() -> str:
    """Our kernels and host code, so that a cached reference of ours is not reused after
    either changes."""
    h = hashlib.blake2b(digest_size=8)
    for d in ("cl", "driver"):
        for p in sorted((ROOT / d).rglob("*")):
            if p.suffix in (".cl", ".py"):
                h.update(p.read_bytes())
    return h.hexdigest()


# --- one scene ---------------------------------------------------------------------------------

def measure_scene(name: str, path: Path, st: dict, python: str, out: Path, log) -> dict:
    threads = os.cpu_count() or 1
    tmp = Path(tempfile.mkdtemp(prefix=f"peers-{name}-"))
    ours = Ours(path)
    w, h = ours.scene.sensor.width, ours.scene.sensor.height
    result = {"scene": name, "file": str(path), "width": w, "height": h,
              "lights": len(ours.scene.lights), "unavailable": {}}
    configs = peer_configs(python, path, threads, luxcore=not st["quick"], tmp=tmp)
    try:
        fns = {f"ours-{n}": (lambda s, sd, n=n: ours.render(n, s, sd)) for n in OUR_ESTIMATORS}
        for n in OUR_ESTIMATORS:
            ours.renderer(n)
        for c in configs:
            log(f"  {name}: starting {c.label}")
            if c.ensure_ready():
                fns[c.label] = c.render
                log(f"  {name}: {c.label} ready in {c.info['load_and_warm_up_s']:.1f} s")
            else:
                result["unavailable"][c.label] = c.failed
                log(f"  {name}: {c.label} unavailable: {c.failed}")
        result["peer_info"] = {c.label: {**c.info, "configuration": c.config}
                               for c in configs if c.info}

        ref_label = next(k for k in REFERENCE_ORDER if k in fns)
        by_label = {c.label: c for c in configs}
        version = (f"{by_label[ref_label].info.get('renderer')} {by_label[ref_label].config}"
                   if ref_label in by_label else _sources_digest())
        ref = reference(lambda s, sd: fns[ref_label](s, sd)[2], ref_label, version, path,
                        st["reference_target"], st["reference_budget_s"], out, log=log)
        ref_err = ref["expected_relmse"]
        result["reference"] = {k: ref[k] for k in ("renderer", "spp", "seconds",
                                                   "expected_relmse", "cached")}
        log(f"  {name}: reference {ref_label}, {ref['spp']} spp, expected relMSE {ref_err:.2e}"
            + (" (cached)" if ref["cached"] else f" ({ref['seconds']:.0f} s)"))

        points = {k: [] for k in fns}
        raw = {k: [] for k in fns}
        one_spp = {k: {"wall": [], "relmse": []} for k in fns}
        last_two = {k: [] for k in fns}

        def call(label, spp, seed):
            wall, phase, img = fns[label](spp, seed)
            e_raw = relmse(img, ref["mean"])
            last_two[label] = (last_two[label] + [img])[-2:]
            return Point(spp, wall, phase, e_raw - ref_err), e_raw

        def drop(label, why):
            result["unavailable"][label] = why
            fns.pop(label)
            log(f"    {label}: dropped: {why}")

        for rep in range(st["one_spp_rounds"]):
            for label in list(fns):
                try:
                    p, e_raw = call(label, 1, 100 + rep)
                except (PeerError, RuntimeError) as e:
                    drop(label, str(e))
                    continue
                one_spp[label]["wall"].append(p.wall_s)
                one_spp[label]["relmse"].append(p.relmse)
                if rep == 0:
                    points[label].append(p)
                    raw[label].append(e_raw)
            log(f"    1 spp, round {rep + 1}: " + ", ".join(
                f"{k} {v['wall'][-1]:.2f} s" for k, v in one_spp.items() if k in fns))
        active = [k for k in fns if go_on(points[k], TARGET / 2, st["max_call_s"], MAX_SPP)]
        spp = 2
        while active:
            for label in active:
                try:
                    p, e_raw = call(label, spp, 2000 + spp)
                except (PeerError, RuntimeError) as e:
                    drop(label, str(e))
                    continue
                points[label].append(p)
                raw[label].append(e_raw)
                log(f"    {label}: {spp} spp, wall {p.wall_s:.2f} s, render "
                    + (f"{p.render_s:.2f} s" if p.render_s is not None else "—")
                    + f", relMSE {p.relmse:.3g}")
            active = [k for k in active if k in fns
                      and go_on(points[k], TARGET / 2, st["max_call_s"], MAX_SPP)]
            spp *= 2

        entrants = {}
        for label in fns:
            pts = points[label]
            fc = fixed_cost(pts, one_spp[label]["wall"])
            ours_timer = label.startswith("ours-")
            if ours_timer:
                fixed, per_spp, phase = fc["own_fixed_s"], fc["own_per_spp_s"], render_phase(pts)
            else:
                fixed, per_spp = fc["slope_fixed_s"], fc["slope_per_spp_s"]
                phase = render_phase(pts, fixed)
            largest = max(pts, key=lambda q: q.spp)
            # The last call (N spp) against the one before (N / 2 spp, a seed of its own).
            a, b = last_two[label][-1], last_two[label][-2]
            entrants[label] = {
                **fc, "fixed_s": fixed, "per_spp_s": per_spp,
                "render_phase": "own timer" if ours_timer else "wall - fixed",
                "relmse_1spp": statistics.fmean(one_spp[label]["relmse"]),
                "ttt_render": time_to(phase, pts, TARGET),
                "ttt_wall": time_to([q.wall_s for q in pts], pts, TARGET),
                "msamples_per_s_render": w * h / per_spp / 1e6,
                "msamples_per_s_wall": w * h * largest.spp / largest.wall_s / 1e6,
                "largest_spp": largest.spp,
                "last_relmse": pts[-1].relmse,
                "agreement": agreement(a, b, ref, b_variance_ratio=2.0) if len(pts) > 1 else None,
                "points": [{"spp": q.spp, "wall_s": q.wall_s, "render_s": r,
                            "own_timer_s": q.render_s, "relmse": q.relmse,
                            "relmse_vs_reference": e}
                           for q, r, e in zip(pts, phase, raw[label])],
            }
            if not ours_timer and "own_fixed_s" in fc:
                entrants[label]["ttt_own_timer"] = time_to([q.render_s for q in pts], pts, TARGET)
        result["entrants"] = entrants
    finally:
        for c in configs:
            c.close()
    return result


# --- report ----------------------------------------------------------------------------------

def run(quick: bool, out_dir: str | os.PathLike | None = None, python: str | None = None,
        log=print, scenes=None) -> dict:
    st = settings(quick)
    out = Path(out_dir or (ROOT / "out" / "bench-peers"))
    out.mkdir(parents=True, exist_ok=True)
    python = python or os.environ.get("MANYLIGHTS_PEER_PYTHON", DEFAULT_PEER_PYTHON)
    t0 = time.perf_counter()
    m0 = machine()
    unavailable = []
    if not Path(python).exists():
        unavailable.append(f"Mitsuba 3, Cycles, LuxCore: no peer Python at {python} (see "
                           "docs/performance.md for the peer environment; or set "
                           "MANYLIGHTS_PEER_PYTHON)")
    cal = (calibrate(python, out, os.cpu_count() or 1, st["calibration_spp"], not quick, log)
           if not unavailable else {})
    names = scenes or (QUICK_SCENES if quick else SCENES)
    unknown = set(names) - set(SCENES)
    if unknown:
        raise SystemExit(f"unknown scenes {sorted(unknown)} (choose from {', '.join(SCENES)})")
    scenes = {}
    for name, path in prepare_scenes(out, names).items():
        log(f"{name}:")
        scenes[name] = measure_scene(name, path, st, python, out, log)
        for label, why in scenes[name].get("unavailable", {}).items():
            unavailable.append(f"{name}, {label}: {why}")
        # Each scene's results as soon as they are in: a later failure keeps them.
        (out / "peers_render.partial.json").write_text(json.dumps(_jsonable(scenes), indent=1))
    rows = [r for s in scenes.values() for r in rows_for(s)]
    import manylights
    notes = [
        f"manylights {manylights.__version__}, repository at {_git_head()}; peers: "
        + "; ".join(sorted({f"{i.get('renderer')} ({i['configuration']})"
                            for s in scenes.values() for i in s.get("peer_info", {}).values()})),
        f"machine: {m0['host']}, {m0['cpus']} cores; load average {m0['load_average']} at the "
        f"start, {machine()['load_average']} at the end; {time.perf_counter() - t0:.0f} s in all",
        f"relMSE against one reference per scene, less the reference's expected relMSE; "
        f"sweeps of 1, 2, 4, ... spp until relMSE < {TARGET / 2}; time to {TARGET} interpolated "
        "on the log-log curve, never extrapolated ('<= x': the first call already reached it)",
        "render phase: ours kernel seconds (+ learned's host learning time), the fixed cost "
        "the rest of the call; peers: wall less the fixed cost, the fixed cost being the "
        "1-spp call less one sample (the slope of wall time from 1 spp to the largest call)",
    ]
    for name, s in scenes.items():
        if "reference" in s:
            ref = s["reference"]
            notes.append(f"{name}: reference {ref['renderer']} at {ref['spp']} spp, expected "
                         f"relMSE {ref['expected_relmse']:.2e}" + (" (cached)" if ref["cached"] else ""))
        for label, e in s.get("entrants", {}).items():
            if "ttt_own_timer" in e:
                t = e["ttt_own_timer"]
                notes.append(f"{name}, {label}: by its own render-phase timer, fixed "
                             f"{e['own_fixed_s']:.3f} s per call, "
                             f"{s['width'] * s['height'] / e['own_per_spp_s'] / 1e6:.3g} M "
                             f"samples/s, time to {TARGET} {ttt_cell(t)}")
            a = e["agreement"]
            if a:
                notes.append(f"{name}, {label}: {e['largest_spp']} spp, relMSE vs reference "
                             f"{a['relmse_vs_ref']:.2e} = own noise {a['own_noise']:.2e} + "
                             f"reference {a['reference_noise']:.2e} + floor {a['bias_floor']:.2e}; "
                             "mean / reference's per channel "
                             + " ".join(f"{x:.4f}" for x in a["mean_ratio"]))
    if cal:
        notes.append("emission units on the calibration scene, peer / ours: " + ", ".join(
            f"{k.split('_')[0]} {v:.4f}" for k, v in cal.items() if k.endswith("_over_ours"))
            + f" (Cycles' conversion uses {CYCLES_RADIANCE_PER_STRENGTH:g} radiance per unit "
            "strength; 1 expected for Mitsuba and LuxCore)")
    if quick:
        unavailable.append("LuxCore: not in --quick (its DLS cache build takes minutes)")
    notes += target_notes(scenes)
    result = section("Render peers: time to relMSE 0.01, render phase and fixed cost",
                     rows, notes, unavailable, machine=m0, settings=st, calibration=cal,
                     scenes=_jsonable(scenes))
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
    ap.add_argument("--quick", action="store_true", help="two scenes, small budgets, no LuxCore")
    ap.add_argument("--scenes", help=f"a comma-separated subset of {','.join(SCENES)}")
    ap.add_argument("-o", "--output", default=str(ROOT / "out" / "bench-peers"))
    ap.add_argument("--peer-python", help="the Python that has mitsuba, bpy and pyluxcore "
                    f"(default $MANYLIGHTS_PEER_PYTHON or {DEFAULT_PEER_PYTHON})")
    args = ap.parse_args(argv)
    result = run(args.quick, args.output, args.peer_python,
                 log=lambda msg: print(msg, flush=True),
                 scenes=args.scenes.split(",") if args.scenes else None)
    print(section_markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
