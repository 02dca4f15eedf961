"""A viewer session: one scene, the settings the page chose (each region's options and spp,
the painted map, the camera), and the render thread that turns them into frames.

The page's requests (`Session.handle`) change the settings under a lock and return at
once; the render thread renders frames of a ProgressiveImage (manylights.view.progressive)
and asks after every pass whether the settings changed since the frame began (the pass
loop's should_stop), so a request interrupts the running frame after its current pass and
the next frame renders the new settings. The thread renders only while a page is
connected, not paused, and some pixel is short of its region's spp. An error in a request
is raised to the caller (ManylightsError, one line) and changes nothing; an error while
rendering is reported to the listeners and rendering waits for the next change."""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from manylights.errors import ManylightsError
from manylights.renderer.options import RenderOptions
from manylights.view import export as exports
from manylights.view.camera import Camera, tan_half_height, write_view
from manylights.view.frames import Frame, make_frame, read_reference
from manylights.view.progressive import ProgressiveImage, Target
from manylights.view.regions import (MAX_REGIONS, RegionSettings, check_region_id,
                                     options_from, paint_rect, paint_stroke, spp_from)

# A frame aims at this many seconds: its sample count doubles while frames are faster than
# half of it and halves while they are slower than twice it, from 1 spp at a run's start
# (a quick first frame).
FRAME_SECONDS = 0.25
PASSES_PER_FRAME = 4
MAX_RUNS = 6           # runs whose curves are kept for the page's plot
SHORT_RUN_SECONDS = 1.0
MAX_POINTS = 5000      # points kept per run
MAX_NAME = 40
# Camera requests' bounds: radians per orbit request, image heights per pan, zoom factor.
MAX_TURN = 2 * math.pi
MAX_PAN = 10.0
ZOOM_RANGE = (1e-3, 1e3)


@dataclass
class _Settings:
    table: dict[int, RegionSettings]
    ids: np.ndarray
    camera: Camera
    generation: int = 0
    version: int = 0
    label: str = ""


class Session:
    """`scene_path` loaded with `defines`; region 0 starts with `options` and `spp`.
    `reference`: an EXR whose R, G, B the relMSE of each frame is measured against (while
    the camera is the scene file's). Exports go to `out_dir` (default: the scene's folder)."""

    def __init__(self, scene_path, *, options: RenderOptions | None = None,
                 spp: int | None = None, seed: int = 0, reference=None, out_dir=None,
                 device: str | None = None, defines: dict | None = None,
                 frame_seconds: float = FRAME_SECONDS):
        from manylights import api
        self.scene_path = Path(scene_path).resolve()
        self.scene = api.load(self.scene_path, **(defines or {}))
        self.sensor0 = self.scene.sensor
        self.defines = dict(defines or {})
        opts = (options or RenderOptions()).validate()
        spp = spp_from(self.scene.sensor.spp if spp is None else spp)
        if not (isinstance(seed, int) and 0 <= seed < 2**32):
            raise ManylightsError(f"the seed must be an integer in 0..2^32-1 (got {seed})")
        self.seed = seed
        self.device = device
        self.frame_seconds = frame_seconds
        self.width, self.height = self.scene.sensor.width, self.scene.sensor.height
        self.reference = read_reference(reference, self.width, self.height)
        self.reference_path = str(reference) if reference is not None else None
        self.out_dir = Path(out_dir).resolve() if out_dir is not None else self.scene_path.parent
        if not self.out_dir.is_dir():
            raise ManylightsError(f"{self.out_dir}: the export folder does not exist")
        camera = Camera.of_scene(self.scene)
        self.camera0 = camera
        self._s = _Settings({0: RegionSettings(opts, spp, "background")},
                            np.zeros((self.height, self.width), np.uint8), camera,
                            label=_describe(opts))
        self._cond = threading.Condition()
        self._requests = threading.Lock()
        self._listeners: set = set()
        self._clients = 0
        self._paused = False
        self._closed = False
        self._status = {"status": "loading", "version": 0, "message": ""}
        self._latest: Frame | None = None
        self._runs: list[dict] = []
        self._done_version = -1     # the version found converged
        self._failed_version = -1   # the version whose render failed
        self.written: dict[str, Path] = {}   # files this session wrote, by file name
        self._thread: threading.Thread | None = None
        self.device_info = ""
        self.frames = 0

    # ---- listeners and clients (any thread) -----------------------------------------

    def start(self) -> "Session":
        """Start the render thread (it builds the device scene at once, then waits for a
        page)."""
        self._thread = threading.Thread(target=self._work, name="manylights-render",
                                        daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 30.0) -> None:
        """Stop rendering (after the current pass) and end the render thread."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)

    def add_listener(self, listener) -> None:
        """`listener.frame(Frame)` and `listener.message(dict)` are called from the render
        thread; they must not block."""
        with self._cond:
            self._listeners.add(listener)

    def remove_listener(self, listener) -> None:
        with self._cond:
            self._listeners.discard(listener)

    def connect(self) -> None:
        """A page is connected: render while any is."""
        with self._cond:
            self._clients += 1
            self._cond.notify_all()

    def disconnect(self) -> None:
        with self._cond:
            self._clients = max(0, self._clients - 1)
            self._cond.notify_all()

    @property
    def latest(self) -> Frame | None:
        with self._cond:
            return self._latest

    def ids(self) -> np.ndarray:
        with self._cond:
            return self._s.ids

    def state(self, runs: bool = False) -> dict:
        """What the page shows of the settings (JSON); with `runs`, the kept runs' curves
        too (what a page that connects has not seen)."""
        from manylights.lights.registry import REGISTRY
        with self._cond:
            s = self._s
            return {
                "type": "state", "version": s.version, "label": s.label,
                "scene": str(self.scene_path), "width": self.width, "height": self.height,
                "seed": self.seed, "paused": self._paused,
                "regions": {str(k): v.record() for k, v in sorted(s.table.items())},
                "camera": s.camera.record(), "reference": self.reference_path,
                "estimators": {name: {"summary": e.summary, "options": list(e.options),
                                      "mis": e.mis, "cost": e.cost}
                               for name, e in sorted(REGISTRY.items())},
                "integrators": ["direct", "path"], "scene_integrator": self.scene.integrator,
                "max_regions": MAX_REGIONS,
                "runs": [{"id": r["id"], "label": r["label"], "points": list(r["points"])}
                         for r in self._runs] if runs else None,
                "status": dict(self._status), "device": self.device_info,
                "out_dir": str(self.out_dir),
            }

    def status(self) -> dict:
        with self._cond:
            return dict(self._status)

    # ---- requests (the server's thread) ---------------------------------------------

    def handle(self, msg: dict) -> dict:
        """Apply one request of the page; what to answer (besides an acknowledgement).
        Raises ManylightsError, changing nothing, when the request is bad."""
        if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
            raise ManylightsError("a request is a JSON object with a 'type'")
        kind = msg["type"]
        handler = _HANDLERS.get(kind)
        if handler is None:
            raise ManylightsError(f"unknown request type '{kind}' "
                                  f"(known: {', '.join(sorted(_HANDLERS))})")
        with self._requests:   # one at a time: a handler reads the settings, then changes them
            return handler(self, msg) or {}

    def _change(self, label: str, **changes) -> dict:
        """Apply `changes` to the settings as a new version and wake the render thread."""
        with self._cond:
            for k, v in changes.items():
                setattr(self._s, k, v)
            self._s.version += 1
            self._s.label = label
            self._cond.notify_all()
            return {"version": self._s.version}

    def _region(self, msg):
        rid = check_region_id(msg.get("id"))
        with self._cond:
            table = dict(self._s.table)
        base = table.get(rid, table[0])
        if rid not in table and len(table) >= MAX_REGIONS:
            raise ManylightsError(f"at most {MAX_REGIONS} regions")
        opts = options_from(msg.get("options", {}), base.options)
        spp = spp_from(msg["spp"]) if "spp" in msg else base.spp
        name = msg.get("name", base.name if rid in table else f"region {rid}")
        if not isinstance(name, str) or len(name) > MAX_NAME:
            raise ManylightsError(f"a region's name is text of at most {MAX_NAME} characters")
        table[rid] = RegionSettings(opts, spp, name)
        return self._change(f"region {rid}: {_describe(opts)}" if rid else _describe(opts),
                            table=table)

    def _delete_region(self, msg):
        rid = check_region_id(msg.get("id"))
        if rid == 0:
            raise ManylightsError("region 0 (the background) cannot be deleted")
        with self._cond:
            table, ids = dict(self._s.table), self._s.ids
        if rid not in table:
            raise ManylightsError(f"no region {rid}")
        del table[rid]
        ids = np.where(ids == rid, 0, ids).astype(ids.dtype)
        return self._change(f"region {rid} deleted", table=table, ids=ids)

    def _clear_regions(self, msg):
        with self._cond:
            table = {0: self._s.table[0]}
        return self._change("regions cleared", table=table,
                            ids=np.zeros((self.height, self.width), np.uint8))

    def _paint(self, msg):
        rid = check_region_id(msg.get("id"))
        shape = msg.get("shape")
        with self._cond:
            table, ids = dict(self._s.table), self._s.ids
        if shape == "rect":
            new = paint_rect(ids, rid, msg.get("x0"), msg.get("y0"), msg.get("x1"), msg.get("y1"))
        elif shape == "stroke":
            new = paint_stroke(ids, rid, msg.get("points"), msg.get("radius"))
        else:
            raise ManylightsError(f"a paint shape is 'rect' or 'stroke' (got {shape!r})")
        if rid not in table:
            if len(table) >= MAX_REGIONS:
                raise ManylightsError(f"at most {MAX_REGIONS} regions")
            table[rid] = RegionSettings(table[0].options, table[0].spp, f"region {rid}")
        return self._change(f"painted region {rid}", table=table, ids=new)

    def _camera(self, msg):
        action = msg.get("action")
        with self._cond:
            cam, gen = self._s.camera, self._s.generation
        if action == "reset":
            new = self.camera0
        elif action == "orbit":
            yaw, pitch = (_bounded(msg.get(k, 0.0), k, MAX_TURN) for k in ("yaw", "pitch"))
            new = cam.orbit(yaw, pitch)
        elif action == "pan":
            dx, dy = (_bounded(msg.get(k, 0.0), k, MAX_PAN) for k in ("dx", "dy"))
            new = cam.pan(dx, dy, tan_half_height(self.sensor0))
        elif action == "zoom":
            f = _bounded(msg.get("factor"), "factor", ZOOM_RANGE[1])
            if not ZOOM_RANGE[0] <= f <= ZOOM_RANGE[1]:
                raise ManylightsError(f"a zoom factor is in {ZOOM_RANGE[0]}..{ZOOM_RANGE[1]}")
            new = cam.zoom(f)
        else:
            raise ManylightsError(f"a camera action is orbit, pan, zoom or reset (got {action!r})")
        try:
            new.sensor(self.sensor0)   # a degenerate lookat fails here, not on the device
        except ValueError as e:
            raise ManylightsError(f"camera: {e}") from None
        return self._change("camera", camera=new, generation=gen + 1)

    def _restart(self, msg):
        with self._cond:
            gen = self._s.generation
        return self._change("restart", generation=gen + 1)

    def _pause(self, msg):
        paused = msg.get("paused")
        if not isinstance(paused, bool):
            raise ManylightsError("pause needs 'paused': true or false")
        with self._cond:
            self._paused = paused
            self._cond.notify_all()
        return {"paused": paused}

    def _save_view(self, msg):
        with self._cond:
            cam = self._s.camera
        out = self.scene_path.with_name(f"{self.scene_path.stem}-view.xml")
        write_view(self.scene_path, cam, out)
        self.written[out.name] = out
        return {"path": str(out), "xml": cam.lookat_xml()}

    def _export(self, msg):
        name = exports.check_name(msg.get("name", "view"))
        frame = self.latest
        if frame is None:
            raise ManylightsError("nothing rendered yet to export")
        t = frame.target
        paths = exports.export(
            self.out_dir, name, scene_path=self.scene_path, ids=t.ids, table=t.table,
            mean=frame.mean, variance=frame.variance, samples=frame.samples, seed=t.seed,
            camera=frame.camera, converged=frame.header["converged"],
            record={"scene": str(self.scene_path), "device": self.device_info,
                    "seconds": frame.header["t"]})
        for p in paths.values():
            self.written[p.name] = p
        return {"files": {k: str(p) for k, p in paths.items()},
                "version": frame.header["version"], "converged": frame.header["converged"]}

    def _state(self, msg):
        return {"state": self.state()}

    # ---- the render thread ----------------------------------------------------------

    def _each_listener(self) -> list:
        with self._cond:
            return list(self._listeners)

    def _emit(self, msg: dict) -> None:
        for li in self._each_listener():
            li.message(msg)

    def _set_status(self, status: str, version: int, message: str = "") -> None:
        with self._cond:
            new = {"status": status, "version": version, "message": message}
            if new == self._status:
                return
            self._status = new
        self._emit({"type": "status", **new})

    def _wait_for_work(self):
        """Block until there is something to render; the settings to render (None: the
        session is closing)."""
        with self._cond:
            while True:
                if self._closed:
                    return None
                s = self._s
                if self._clients == 0:
                    why = "idle"
                elif self._paused:
                    why = "paused"
                elif s.version == self._failed_version:
                    why = None   # the error stays on show
                elif s.version == self._done_version:
                    why = "converged"
                else:
                    return _Settings(s.table, s.ids, s.camera, s.generation, s.version, s.label)
                if why and self._status["status"] != why:
                    self._status = {"status": why, "version": s.version, "message": ""}
                    msg = {"type": "status", **self._status}
                    self._cond.release()
                    try:
                        self._emit(msg)
                    finally:
                        self._cond.acquire()
                    continue
                self._cond.wait()

    def _changed(self, version: int) -> bool:
        with self._cond:
            return self._s.version != version

    def _interrupted(self, version: int) -> bool:
        with self._cond:
            return (self._closed or self._paused or self._clients == 0
                    or self._s.version != version)

    def _work(self) -> None:
        from manylights.renderer.passes import DeviceScene
        try:
            ds = DeviceScene(self.scene, self.device)
        except Exception as e:  # noqa: BLE001 - reported to the page; the server lives on
            self._report(e, 0)
            return
        self.device_info = str(ds.device_info)
        self._emit(self.state())
        image = ProgressiveImage(ds)
        camera = self.camera0
        run = None
        increment = 1
        while (s := self._wait_for_work()) is not None:
            try:
                if s.camera != camera:
                    image.move_camera(s.camera.sensor(self.sensor0))
                    camera = s.camera
                target = Target(s.ids, s.table, self.seed, s.generation)
                if image.apply(target) or run is None:
                    run = self._new_run(s.label)
                    increment = 1
                # A few passes a frame: a request waits for the current pass, not the frame.
                jobs = image.jobs(target, increment, -(-increment // PASSES_PER_FRAME))
                if not jobs:
                    with self._cond:
                        self._done_version = s.version
                    continue
                self._set_status("rendering", s.version)
                t0 = time.perf_counter()
                out = image.render(jobs, should_stop=lambda: self._interrupted(s.version))
                seconds = time.perf_counter() - t0
                run["seconds"] += seconds
                if out.partial and self._changed(s.version):
                    continue   # stopped for new settings: the next frame shows them
                self._publish(image, target, s, camera, run, out, seconds)
                if not out.partial:
                    if seconds < self.frame_seconds / 2:
                        increment *= 2
                    elif seconds > 2 * self.frame_seconds and increment > 1:
                        increment //= 2
            except Exception as e:  # noqa: BLE001 - reported to the page; the server lives on
                with self._cond:
                    self._failed_version = s.version
                self._report(e, s.version)

    def _report(self, e: Exception, version: int) -> None:
        if isinstance(e, ManylightsError):
            message = str(e)
        else:
            traceback.print_exc(file=sys.stderr)
            message = f"{type(e).__name__}: {e} (a bug in manylights; the traceback is on " \
                      f"the server's terminal)"
        self._set_status("error", version, message)
        self._emit({"type": "error", "message": message, "version": version})

    def _new_run(self, label: str) -> dict:
        """A new run (a curve on the page's plot). A run cut short by another of the same
        kind (the many small moves of one camera drag) is dropped, so that the runs kept
        are worth comparing; the page is told which runs are kept."""
        now = time.perf_counter()
        with self._cond:
            rid = self._runs[-1]["id"] + 1 if self._runs else 1
            if self._runs and self._runs[-1]["label"] == label \
                    and now - self._runs[-1]["t0"] < SHORT_RUN_SECONDS:
                self._runs.pop()
            # seconds: the run's render time so far (what its curve is plotted against;
            # time paused, idle or converged does not count).
            run = {"id": rid, "label": label, "t0": now, "seconds": 0.0, "points": []}
            self._runs.append(run)
            del self._runs[:-MAX_RUNS]
            kept = [r["id"] for r in self._runs]
        self._emit({"type": "runs", "runs": kept})
        return run

    def _publish(self, image: ProgressiveImage, target: Target, s: _Settings,
                 camera: Camera, run: dict, out, seconds: float) -> None:
        self.frames += 1
        frame = make_frame(image, target, camera, number=self.frames, run=run,
                           version=s.version, t=run["seconds"], loop=out,
                           seconds=seconds, reference=self.reference)
        h = frame.header
        with self._cond:
            self._latest = frame
            if len(run["points"]) < MAX_POINTS:
                run["points"].append([h["t"], h["spp_mean"], h["relmse"], h["est_relmse"]])
            if h["converged"]:
                self._done_version = s.version
        for li in self._each_listener():
            li.frame(frame)
        if h["converged"]:
            self._set_status("converged", s.version)


def _bounded(v, what: str, limit: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or abs(v) > limit:
        raise ManylightsError(f"{what} must be a number of magnitude at most {limit:g} "
                              f"(got {v!r})")
    return float(v)


def _describe(o: RenderOptions) -> str:
    """A run's label: the estimator and the options that differ from the defaults."""
    d = RenderOptions(estimator=o.estimator)
    extra = [f"{k}={getattr(o, k)}" for k in o.as_dict()
             if k != "estimator" and getattr(o, k) != getattr(d, k)]
    return o.estimator + (f" ({', '.join(extra)})" if extra else "")


_HANDLERS = {
    "region": Session._region, "delete_region": Session._delete_region,
    "clear_regions": Session._clear_regions, "paint": Session._paint,
    "camera": Session._camera, "restart": Session._restart, "pause": Session._pause,
    "save_view": Session._save_view, "export": Session._export, "state": Session._state,
}
