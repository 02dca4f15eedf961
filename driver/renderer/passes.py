"""Passes of samples on a device: a scene's buffers (DeviceScene), the program of one set of
options (Renderer), and a full frame's float64 sums kept on the device (DeviceSums)."""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field

import numpy as np

from manylights.lights import registry as est
from manylights.lights.structures import LIGHT_STRUCTURES, build_structures
from manylights.renderer.accumulate import Accumulator
from manylights.renderer.records import camera_record, light_records, material_records
from manylights.renderer.scene_params import (COUNTERS as COUNTER_DECLS, RENDER_PASS,
                                              RENDER_PASS_SUMS, SCENE_PARAMS, scene_scalars)
from manylights.accel.bvh import build_bvh
from manylights.renderer.device import get_context
from manylights.errors import ManylightsError
from manylights.renderer.program import build, render_program_spec, resolve_integrator
from manylights.renderer.memory import check_pass_fits, check_scene_fits, device_memory_errors
from manylights.renderer.options import RenderOptions
from manylights.scene.model import Scene
from manylights.accel.wide_bvh import build_wide_bvh, slot_values

LOCAL_SIZE = 64
# Samples (pixels x spp, weighted by shadow rays per sample) one pass aims at: big enough to
# keep the device busy, small enough for a responsive progress bar and Ctrl-C.
SAMPLES_PER_PASS = 1 << 20


# Buffers of the light structures a program may read (placeholders where it does not).
STRUCTURE_BUFFERS = tuple(p.name for s in LIGHT_STRUCTURES.values() for p in s.buffers)

# Per work-item counters the kernels write (scene_params.COUNTERS, struct Counters), in order;
# those named dropped_* count light samples dropped.
COUNTERS = tuple(c.name for c in COUNTER_DECLS)
DROPPED_COUNTERS = tuple(n for n in COUNTERS if n.startswith("dropped_"))
# The counter that says how many records a work-item of a learning pass wrote.
LEARNED_OUTCOMES = COUNTERS.index("learned_outcomes")


@dataclass
class PassResult:
    samples: np.ndarray     # (k, P, 3) float32, sample-major
    shadow_rays: int
    kernel_seconds: float
    # Light samples dropped (contributing 0) because their density is undefined or overflows.
    dropped: dict = field(default_factory=dict)
    # Every counter's total (COUNTERS), shadow_rays and the dropped ones included.
    counters: dict = field(default_factory=dict)


# Pixel lists and sample ranges whose device copies a renderer keeps (more than a plan has
# regions).
PIXEL_BUFFERS_KEPT = 16
# Scratch memory one pass may use for contribution-cdf's per-work-item CDFs.
CDF_SCRATCH_BYTES = 256 << 20


def shadow_rays_per_sample(scene: Scene, options: RenderOptions) -> int:
    """Roughly the shadow rays (or work of the same cost) per camera sample, for sizing
    passes."""
    per_vertex = est.get(options.estimator).relative_cost(max(len(scene.lights), 1), options)
    integrator, _ = resolve_integrator(scene, options)
    depth = 1 if integrator == "direct" else 3
    return max(1, per_vertex * depth)


def default_pass_size(scene: Scene, options: RenderOptions | str,
                      num_pixels: int | None = None) -> int:
    """Samples per pixel of one pass over `num_pixels` pixels (default: the whole film), so
    that a pass is about SAMPLES_PER_PASS shadow rays: needs no device, no Renderer."""
    if isinstance(options, str):
        options = RenderOptions(estimator=options)
    n = num_pixels or scene.sensor.width * scene.sensor.height
    return max(1, SAMPLES_PER_PASS // (n * shadow_rays_per_sample(scene, options)))


@device_memory_errors("uploading the scene")
def _upload(ctx, a: np.ndarray, writable: bool = False):
    import pyopencl as cl
    a = np.ascontiguousarray(a)
    if a.nbytes == 0:  # OpenCL refuses zero-size buffers
        a = np.zeros(1, a.dtype)
    access = cl.mem_flags.READ_WRITE if writable else cl.mem_flags.READ_ONLY
    return cl.Buffer(ctx, access | cl.mem_flags.COPY_HOST_PTR, hostbuf=a)


class DeviceScene:
    """A scene's buffers on one device: geometry in BVH order, materials, lights, camera, and
    the light structures estimators need, each built on first use. Shared by the renderers
    of the regions of one image, so the BVH is built once per scene."""

    def __init__(self, scene: Scene, device: str | None = None):
        self.scene = scene
        self.ctx, self.queue, self.device_info = get_context(device)
        check_scene_fits(scene.num_triangles, len(scene.lights), (), self.ctx)
        t0 = time.perf_counter()
        self.bvh = build_bvh(scene.triangles)
        self.wide_bvh = wide = build_wide_bvh(self.bvh, scene.triangles)
        self.bvh_seconds = time.perf_counter() - t0
        slot = wide.slot_triangle
        ctx = self.ctx
        self.buffers = {
            "tri_packets": _upload(ctx, wide.packets),
            "tri_material": _upload(ctx, slot_values(slot, scene.tri_material, 0)),
            "tri_light": _upload(ctx, slot_values(slot, scene.tri_light, -1)),
            "nodes": _upload(ctx, wide.nodes),
            "materials": _upload(ctx, material_records(scene)),
            "lights": _upload(ctx, light_records(scene.lights)),
            "camera": _upload(ctx, camera_record(scene.sensor)),
        }
        # The device has its copies; the host keeps the map from slots to triangles.
        wide.packets = wide.nodes = None
        self._dummy = _upload(ctx, np.zeros(1, np.int32))
        self.structure_seconds = {}
        self._built = set()
        self._renderers: dict = {}
        unknown = set(self.buffers) - {p.name for p in SCENE_PARAMS}
        assert not unknown, f"buffers that are no scene parameter: {sorted(unknown)}"

    def renderer(self, options: "RenderOptions") -> "Renderer":
        """The Renderer of `options` on this scene, made on first use and kept: the regions
        and rounds of selective renders, and repeated renders, reuse its program, kernels
        and buffers."""
        options = options.validate()
        r = self._renderers.get(options)
        if r is None:
            r = self._renderers[options] = Renderer(self.scene, options, device_scene=self)
        return r

    def structure(self, name: str):
        """The device buffer `name` of a light structure (STRUCTURE_BUFFERS), once built; a
        placeholder when no estimator of this scene has needed it."""
        if name not in self.buffers:
            return self._dummy
        return self.buffers[name]

    def ensure_structures(self, names) -> None:
        """Build and upload the light structures `names` (LIGHT_STRUCTURES) not built yet."""
        missing = [n for n in dict.fromkeys(names) if n not in self._built]
        if not missing:
            return
        check_scene_fits(self.scene.num_triangles, len(self.scene.lights),
                         [n for n in LIGHT_STRUCTURES if n in missing or n in self._built],
                         self.ctx)
        for n in missing:
            t0 = time.perf_counter()
            writable = {p.name: p.writable for p in LIGHT_STRUCTURES[n].buffers}
            for k, a in build_structures(self.scene, [n], self.bvh).items():
                self.buffers[k] = _upload(self.ctx, a, writable[k])
            self._built.add(n)
            self.structure_seconds[n] = time.perf_counter() - t0


class Renderer:
    """A scene on a device, ready to render passes with one set of RenderOptions."""

    def __init__(self, scene: Scene, options: RenderOptions | str = "uniform",
                 device: str | None = None, device_scene: DeviceScene | None = None):
        import pyopencl as cl
        if isinstance(options, str):
            options = RenderOptions(estimator=options)
        self.options = options.validate()
        self.scene = scene
        self.estimator = est.get(options.estimator)
        self.spec = render_program_spec(scene, options)
        if device_scene is None or device_scene.scene is not scene:
            device_scene = DeviceScene(scene, device)
        self.device_scene = ds = device_scene
        self.ctx, self.queue, self.device_info = ds.ctx, ds.queue, ds.device_info
        self.bvh, self.bvh_seconds = ds.bvh, ds.bvh_seconds
        ds.ensure_structures(self.spec.structures)
        self.buffers = dict(ds.buffers)
        for name in STRUCTURE_BUFFERS:
            self.buffers[name] = ds.structure(name)
        self.scalars = scene_scalars(scene)
        self.num_emitter_triangles = self.scalars["num_emitter_triangles"]
        self.width = scene.sensor.width
        self.height = scene.sensor.height
        self.num_pixels = self.width * self.height
        self.all_pixels = np.arange(self.num_pixels, dtype=np.uint32)
        self._pixel_buffers = {}
        # The learned state of each render of this renderer's (by pixel list), for an
        # estimator that learns (registry: learns).
        self._learners: dict = {}
        self._learned_layout = None
        self.last_learner = None
        self._priming_seconds = 0.0     # kernel seconds of a priming pass not yet reported
        # Work-items per launch: all of a pass's pixels, unless each needs scratch memory.
        n_lights = max(len(scene.lights), 1)
        if self.spec.has("CDF_SCRATCH"):
            per_item = 4 * n_lights
            self.max_items = max(LOCAL_SIZE, (CDF_SCRATCH_BYTES // per_item) // LOCAL_SIZE * LOCAL_SIZE)
            with device_memory_errors("allocating contribution-cdf's scratch"):
                self.buffers["cdf"] = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE,
                                                self.max_items * per_item)
        else:
            self.max_items = 1 << 30
            self.buffers["cdf"] = ds.structure("none")

        t0 = time.perf_counter()
        self.program = build(self.ctx, self.spec)
        self.kernel = cl.Kernel(self.program, "render_pass")
        # Devices with doubles keep a full-frame render's sums themselves (cl/renderer/render_pass.cl).
        kernels = {k.function_name for k in self.program.all_kernels()}
        self.sums_kernel = (cl.Kernel(self.program, "render_pass_sums")
                            if "render_pass_sums" in kernels else None)
        # And they make a learning estimator's tables (lights.learned_tables).
        self._device_tables = None
        if self.estimator.learns:
            from manylights.lights.learned_tables import DeviceTables
            self._device_tables = DeviceTables.for_context(self.ctx, self.queue)
        self.compile_seconds = time.perf_counter() - t0

    @property
    def shadow_rays_per_sample(self) -> int:
        """Roughly the shadow rays per camera sample, for sizing passes."""
        return shadow_rays_per_sample(self.scene, self.options)

    def default_pass_size(self, num_pixels: int | None = None) -> int:
        return default_pass_size(self.scene, self.options, num_pixels or self.num_pixels)

    def _device_copy(self, a: np.ndarray):
        """A read-only device copy of uint32 array `a`, kept for the arrays used most
        recently (a selective render cycles through its regions' pixel lists and sample
        ranges pass after pass). Keyed by the contents, not the address: an array changed in
        place must not reuse a stale copy."""
        import pyopencl as cl
        key = hashlib.blake2b(a.tobytes(), digest_size=16).digest()
        buf = self._pixel_buffers.pop(key, None)
        if buf is None:
            buf = cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                            hostbuf=a)
            while len(self._pixel_buffers) >= PIXEL_BUFFERS_KEPT:
                self._pixel_buffers.pop(next(iter(self._pixel_buffers)))
        self._pixel_buffers[key] = buf  # most recent last
        return buf

    def _pixels_buffer(self, pixels: np.ndarray | None):
        """The device copy of a pixel list (default: all pixels) and its length."""
        pixels = self.all_pixels if pixels is None else np.ascontiguousarray(pixels, np.uint32)
        return self._device_copy(pixels), pixels.shape[0]

    def _ranges_buffer(self, ranges: np.ndarray | None, n: int):
        """The device copy of per-item sample ranges ((n, 2) uint32: first sample, end), or
        None (a NULL argument: every item renders the pass's samples)."""
        if ranges is None:
            return None
        ranges = np.ascontiguousarray(ranges, np.uint32)
        if ranges.shape != (n, 2):
            raise ValueError(f"ranges must be (pixels, 2), got {ranges.shape}")
        return self._device_copy(ranges)

    def _args(self, signature, pass_values: dict, item0: int, items: int, outputs: dict
              ) -> tuple:
        """The arguments of `signature` (scene_params.RENDER_PASS or RENDER_PASS_SUMS) by
        name: the renderer's buffers and scalars, the pass's values (_pass_values), this
        launch's items and the kernel's `outputs`."""
        return signature.args({**self.buffers, **self.scalars, **pass_values, "item0": item0,
                               "num_items": items, **outputs})

    @staticmethod
    def _pass_values(pix_buf, n, seed, sample0, count, ranges_buf) -> dict:
        return {"pixels": pix_buf, "num_pixels": n, "seed": seed, "sample0": sample0,
                "num_samples": count, "item_range": ranges_buf}

    def _check_pass(self, seed, sample0, count):
        if count < 1:
            raise ValueError("a pass needs at least one sample")
        if not (0 <= sample0 and sample0 + count <= 2**32 and 0 <= seed < 2**32):
            raise ManylightsError("seed and sample indices must fit in 32 bits")

    def _launch(self, kernel, n, args, recording=None, counters_buf=None):
        """Enqueue kernel over n work-items, in chunks of max_items; its events. With a
        learning pass's `recording` (lights.learner.Recording), chunks of at most its
        per_launch items, whose records it counts after each (their numbers are in
        counters_buf) before the next reuses its buffer."""
        import pyopencl as cl
        step = self.max_items if recording is None else min(self.max_items,
                                                            recording.per_launch)
        events = []
        for item0 in range(0, n, step):
            items = min(step, n - item0)
            kernel.set_args(*args(item0, items))
            global_size = ((items + LOCAL_SIZE - 1) // LOCAL_SIZE) * LOCAL_SIZE
            events.append(cl.enqueue_nd_range_kernel(self.queue, kernel, (global_size,),
                                                     (LOCAL_SIZE,)))
            if recording is not None:
                recording.collect(item0, items, events[-1], counters_buf, LEARNED_OUTCOMES,
                                  len(COUNTERS))
        return events

    @device_memory_errors("rendering a pass")
    def run_pass(self, seed: int, sample0: int, count: int,
                 pixels: np.ndarray | None = None, ranges: np.ndarray | None = None
                 ) -> PassResult:
        """Samples sample0 .. sample0 + count - 1 of each pixel in `pixels` (default: all).
        With `ranges` ((pixels, 2): first, end), pixel i's samples first_i + sample0 ..,
        those before end_i (pass_counts); its slots past them in `samples` are zeros."""
        self._check_pass(seed, sample0, count)
        parts = [self._run_pass(seed, s0, c, pixels, ranges, rec)
                 for s0, c, rec in self._learning_pieces(seed, sample0, count, pixels, ranges)]
        res = parts[0] if len(parts) == 1 else _joined(parts, samples_axis=0)
        res.kernel_seconds += self._take_priming_seconds()
        return res

    def _run_pass(self, seed, sample0, count, pixels, ranges, recording) -> PassResult:
        import pyopencl as cl
        pix_buf, n = self._pixels_buffer(pixels)
        ranges_buf = self._ranges_buffer(ranges, n)
        check_pass_fits(count, n, self.ctx, per_pixel_bytes=4 * len(COUNTERS))
        counters = np.empty((n, len(COUNTERS)), np.uint32)
        if ranges_buf is None:
            out = np.empty((count, n, 3), np.float32)
            out_buf = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
        else:
            # The slots a ranged item does not render read back as zeros, not stale memory.
            out = np.zeros((count, n, 3), np.float32)
            out_buf = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR,
                                hostbuf=out)
        counters_buf = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, counters.nbytes)
        values = self._pass_values(pix_buf, n, seed, sample0, count, ranges_buf)
        outputs = {"out": out_buf, "counters_out": counters_buf,
                   **(recording.args if recording else {})}
        events = self._launch(self.kernel, n, lambda item0, items: self._args(
            RENDER_PASS, values, item0, items, outputs), recording, counters_buf)
        cl.enqueue_copy(self.queue, out, out_buf, wait_for=events)
        res = self._pass_result(events, counters, counters_buf, out)
        res.kernel_seconds += self._recount(recording, seed, sample0, count, pixels, ranges)
        return res

    @device_memory_errors("rendering a pass")
    def run_pass_sums(self, sums: "DeviceSums", seed: int, sample0: int, count: int,
                      pixels: np.ndarray | None = None, by_item: bool = False,
                      ranges: np.ndarray | None = None) -> PassResult:
        """As run_pass, the samples added to the device's sums instead (render_pass_sums), at
        each pixel's index or, `by_item`, at its place in `pixels` (sums of len(pixels));
        pixels default to all, in scanline order (Morton order measured no faster here). The
        PassResult has no samples (an empty array); the non-finite ones are counted into the
        accumulator as Accumulator.add would."""
        self._check_pass(seed, sample0, count)
        parts = [self._run_pass_sums(sums, seed, s0, c, pixels, by_item, ranges, rec)
                 for s0, c, rec in self._learning_pieces(seed, sample0, count, pixels, ranges)]
        res = parts[0] if len(parts) == 1 else _joined(parts, samples_axis=None)
        res.kernel_seconds += self._take_priming_seconds()
        return res

    def _run_pass_sums(self, sums, seed, sample0, count, pixels, by_item, ranges, recording
                       ) -> PassResult:
        import pyopencl as cl
        pix_buf, n = self._pixels_buffer(pixels)
        ranges_buf = self._ranges_buffer(ranges, n)
        counters = np.empty((n, len(COUNTERS)), np.uint32)
        nonfinite = np.empty(n, np.uint32)
        counters_buf = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, counters.nbytes)
        values = self._pass_values(pix_buf, n, seed, sample0, count, ranges_buf)
        outputs = {"sum": sums.sum, "sum_sq": sums.sum_sq, "count": sums.count,
                   "nonfinite": sums.nonfinite, "counters_out": counters_buf,
                   "by_item": int(by_item), **(recording.args if recording else {})}
        events = self._launch(self.sums_kernel, n, lambda item0, items: self._args(
            RENDER_PASS_SUMS, values, item0, items, outputs), recording, counters_buf)
        cl.enqueue_copy(self.queue, nonfinite, sums.nonfinite, wait_for=events)
        res = self._pass_result(events, counters, counters_buf, np.zeros((0, n, 3), np.float32))
        sums.acc.nonfinite += int(nonfinite.sum(dtype=np.int64))
        res.kernel_seconds += self._recount(recording, seed, sample0, count, pixels, ranges)
        return res

    def _recount(self, recording, seed, sample0, count, pixels, ranges) -> float:
        """Render again the items of a learning pass whose records did not fit their share
        (lights.learner), alone and with room for all: the same samples, so the same records,
        which are counted; the samples themselves are thrown away. Its kernel seconds."""
        import pyopencl as cl
        if recording is None:
            return 0.0
        idx, need = recording.overflowed()
        if not idx.size:
            return 0.0
        pixels = self.all_pixels if pixels is None else np.ascontiguousarray(pixels, np.uint32)
        pix_buf, m = self._pixels_buffer(pixels[idx])
        ranges_buf = self._ranges_buffer(
            None if ranges is None else np.ascontiguousarray(ranges, np.uint32)[idx], m)
        again = recording.learner.recording(True, count, m, capacity=int(need.max()))
        again.item_rows = idx
        again.defer = recording.defer
        mf = cl.mem_flags
        counters_buf = cl.Buffer(self.ctx, mf.WRITE_ONLY, 4 * len(COUNTERS) * m)
        outputs = {"out": cl.Buffer(self.ctx, mf.WRITE_ONLY, 12 * count * m),
                   "counters_out": counters_buf, **again.args}
        values = self._pass_values(pix_buf, m, seed, sample0, count, ranges_buf)
        events = self._launch(self.kernel, m, lambda item0, items: self._args(
            RENDER_PASS, values, item0, items, outputs), again, counters_buf)
        self.queue.finish()
        if again.overflow or again.counted != int(need.sum()):
            raise AssertionError("a learning pass's items recorded other outcomes when "
                                 "rendered again: the records are not a function of the "
                                 "samples")
        return sum((ev.profile.end - ev.profile.start) * 1e-9 for ev in events)

    def resume_learning(self, state: dict, pixels: np.ndarray | None = None) -> None:
        """The learned state (Learner.state) of a partial render, for its next passes."""
        learner = self._new_learner()
        learner.restore(state)
        self._learners[self._learner_key(pixels)] = learner

    def _new_learner(self):
        """An untrained Learner of this scene's learned layout (made once per renderer)."""
        from manylights.lights.learned import layout_of
        from manylights.lights.learner import Learner, outcomes_per_sample
        if self._learned_layout is None:
            self._learned_layout = layout_of(self.scene)
        integrator, max_depth = resolve_integrator(self.scene, self.options)
        per_sample = outcomes_per_sample(integrator, max_depth, self.options.rr_depth,
                                         self.options.shadow_rays)
        return Learner(self.ctx, self.queue, self._learned_layout, per_sample,
                       device_tables=self._device_tables)

    @staticmethod
    def _learner_key(pixels) -> bytes:
        return b"all" if pixels is None else hashlib.blake2b(
            np.ascontiguousarray(pixels, np.uint32).tobytes(), digest_size=16).digest()

    def _prime(self, learner, seed, pixels) -> None:
        """A new learner's first tables, before sample 0 (learned.PRIME_STRIDE): one sample
        of every PRIME_STRIDE-th pixel of the render's (or region's) list, at sample index
        PRIME_SAMPLE, which no image sample has (Philox's numbers for it are independent of
        theirs), chosen by the tree; its records summed (in the window's canonical order, as
        its own window), the samples thrown away, and its kernel seconds added to the
        pass's."""
        from manylights.lights.learned import PRIME_SAMPLE, PRIME_STRIDE
        if not PRIME_STRIDE or learner.per_sample == 0 or not learner.learning(0):
            return
        subset = (self.all_pixels if pixels is None
                  else np.ascontiguousarray(pixels, np.uint32))[::PRIME_STRIDE]
        res = self._run_pass(seed, PRIME_SAMPLE, 1, subset, None,
                             learner.recording(True, 1, len(subset)))
        self._priming_seconds += res.kernel_seconds
        learner.prime(len(subset))

    def _take_priming_seconds(self) -> float:
        t, self._priming_seconds = self._priming_seconds, 0.0
        return t

    def _learning_pieces(self, seed, sample0, count, pixels, ranges):
        """Yield (first sample, count, recording) of the launches of a pass: one, with no
        recording, for an estimator that does not learn. A learning one's pass is cut where
        its tables change (learned.split_at_boundaries), each piece's tables made just before
        it is yielded (so after the pieces before it have run, and their records have been
        counted), with its Recording (lights.learner): its render's Learner's buffers, by
        pixel list (a new render starts at sample 0), and the counting of its outcomes while
        the render learns. With per-item ranges the items' sample indices differ, so the
        tables stay as the render's earlier passes left them, and every sample is counted."""
        if not self.estimator.learns:
            yield sample0, count, None
            return
        from manylights.lights.learned import split_at_boundaries
        key = self._learner_key(pixels)
        learner = self._learners.get(key)
        if learner is None or (sample0 == 0 and ranges is None):
            learner = self._learners[key] = self._new_learner()
            if ranges is None:
                self._prime(learner, seed, pixels)
        self.last_learner = learner
        n = self.num_pixels if pixels is None else len(pixels)
        if ranges is not None:
            rec = learner.recording(True, count, n)
            rec.defer = False
            yield sample0, count, rec
            return
        for s0, c in split_at_boundaries(sample0, count):
            learner.prepare(s0)
            yield s0, c, learner.recording(learner.learning(s0), c, n)

    def _pass_result(self, events, counters, counters_buf, samples) -> PassResult:
        """Wait for a pass's launches; its counters' totals and kernel seconds."""
        import pyopencl as cl
        cl.enqueue_copy(self.queue, counters, counters_buf, wait_for=events)
        self.queue.finish()
        kernel_seconds = sum((ev.profile.end - ev.profile.start) * 1e-9 for ev in events)
        totals = dict(zip(COUNTERS, (int(v) for v in counters.sum(axis=0, dtype=np.int64))))
        return PassResult(samples, totals["shadow_rays"], kernel_seconds,
                          {k: totals[k] for k in DROPPED_COUNTERS}, totals)


def _joined(parts: list[PassResult], samples_axis) -> PassResult:
    """One PassResult of the consecutive pieces of a pass."""
    samples = (np.concatenate([p.samples for p in parts], axis=samples_axis)
               if samples_axis is not None else parts[0].samples)
    counters = {k: sum(p.counters[k] for p in parts) for k in parts[0].counters}
    return PassResult(samples, sum(p.shadow_rays for p in parts),
                      sum(p.kernel_seconds for p in parts),
                      {k: counters[k] for k in parts[0].dropped}, counters)


def pass_counts(ranges: np.ndarray, sample0: int, count: int) -> np.ndarray:
    """Samples each item of a pass with per-item `ranges` renders (cl/renderer/render_pass.cl's
    pass_samples): those of first + sample0 .. first + sample0 + count - 1 before end."""
    first = ranges[:, 0].astype(np.int64) + sample0
    return np.clip(ranges[:, 1].astype(np.int64) - first, 0, count)


class DeviceSums:
    """A full-frame render's float64 accumulators on the device (render_pass_sums adds to
    them), uploaded from and read back into an Accumulator."""

    def __init__(self, renderer: "Renderer", acc: Accumulator):
        import pyopencl as cl
        mf = cl.mem_flags
        ctx = renderer.ctx
        with device_memory_errors("allocating the accumulators"):
            self.sum = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR,
                                 hostbuf=np.ascontiguousarray(acc.sum))
            self.sum_sq = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR,
                                    hostbuf=np.ascontiguousarray(acc.sum_sq))
            self.count = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR,
                                   hostbuf=acc.count.astype(np.uint64))
            self.nonfinite = cl.Buffer(ctx, mf.READ_WRITE, 4 * acc.num_pixels)
        self.acc = acc
        self.queue = renderer.queue

    def read_back(self) -> Accumulator:
        import pyopencl as cl
        count = np.empty(self.acc.num_pixels, np.uint64)
        cl.enqueue_copy(self.queue, self.acc.sum, self.sum)
        cl.enqueue_copy(self.queue, self.acc.sum_sq, self.sum_sq)
        cl.enqueue_copy(self.queue, count, self.count)
        self.queue.finish()
        self.acc.count[:] = count
        return self.acc
