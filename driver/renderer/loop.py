"""The plain render, and the resumed one: passes of all pixels in sample order, handed to
the pass loop (manylights.renderer.passloop), and the run record.

A pass is (seed, first sample index, sample count, pixel list): any process holding the
scene can render any pass, and the result depends only on those numbers.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from manylights.version import __version__
from manylights.errors import ManylightsError
from manylights.renderer.accumulate import Accumulator
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import Renderer, default_pass_size
from manylights.renderer.passloop import (LoopResult, Pass, Sink, check_spp, run_passes,
                                          sample_passes, shadow_ray_record, start_accumulator)
from manylights.renderer.progress import Progress
from manylights.scene.model import Scene


@dataclass
class RenderResult:
    mean: np.ndarray          # (H, W, 3) float64
    variance: np.ndarray      # (H, W, 3) float64, variance of the pixel mean
    samples: np.ndarray       # (H, W) int64 samples accumulated per pixel
    metadata: dict = field(default_factory=dict)
    # The float64 accumulators (for resuming a partial render: output.write_accumulators).
    accumulator: Accumulator | None = field(default=None, repr=False, compare=False)

    @property
    def partial(self) -> bool:
        return bool(self.metadata.get("partial", False))


def render(scene: Scene, options: RenderOptions | str = "uniform", spp: int | None = None,
           seed: int = 0,
           pass_size: int | None = None, device: str | None = None,
           renderer: Renderer | None = None, progress: bool = False,
           should_stop=None, accumulator: Accumulator | None = None,
           start_sample: int = 0, device_sums: bool | None = None) -> RenderResult:
    """Render `spp` samples per pixel (default: the scene's) in passes.

    `should_stop()` is asked after every pass; when it says yes, the render ends there and
    its result is marked partial. Resuming: `accumulator` holds samples 0 .. start_sample - 1
    of every pixel (same scene, options and seed); the render adds start_sample .. spp - 1 to
    it, so the result is bit for bit that of an uninterrupted render.

    `device_sums`: keep the sums on the device (render_pass_sums) rather than copying every
    sample to the host; the same image bit for bit. Default: where the device has doubles."""
    wall0 = time.perf_counter()
    spp = check_spp(scene.sensor.spp if spp is None else spp)
    r = renderer or Renderer(scene, options, device)
    if r.estimator.learns and start_sample > 0:
        if accumulator is None or accumulator.learned is None:
            raise ManylightsError(f"{r.estimator.name} cannot resume without its learned state "
                                  "(the partial render's resume file keeps it)")
        r.resume_learning(accumulator.learned)
    k = pass_size or default_pass_size(scene, r.options)
    acc = start_accumulator(r.num_pixels, spp, accumulator, start_sample)
    if device_sums is None:
        device_sums = r.sums_kernel is not None
    elif device_sums and r.sums_kernel is None:
        raise ManylightsError(f"{r.device_info} has no double precision for device sums")
    sink = Sink(acc, r if device_sums else None)
    bar = Progress(spp, enabled=progress)
    out = run_passes(plain_passes(r, sink, seed, start_sample, spp, k), bar=bar,
                     bar_at=start_sample, bar_step=lambda p: p.count, should_stop=should_stop)
    bar.close()
    result = plain_result(scene, r.spec, r.options, acc, out, seed=seed, spp=spp,
                          start_sample=start_sample, pass_size=k,
                          wall=time.perf_counter() - wall0, compile_seconds=r.compile_seconds,
                          bvh_seconds=r.bvh_seconds, device=str(r.device_info),
                          device_version=r.device_info.version)
    if r.last_learner is not None:
        result.metadata.update(r.last_learner.record())
        acc.learned = r.last_learner.state()
    return result


def plain_passes(renderer, sink: Sink, seed: int, start: int, spp: int,
                 pass_size: int) -> Iterator[Pass]:
    """Samples start .. spp - 1 of every pixel, `pass_size` at a time."""
    for s0, count in sample_passes(start, spp, pass_size):
        yield Pass(renderer, seed, s0, count, sink)


def plain_result(scene: Scene, spec, options: RenderOptions, acc: Accumulator,
                 out: LoopResult, *, seed: int, spp: int, start_sample: int, pass_size: int,
                 wall: float, compile_seconds: float, bvh_seconds: float, device: str,
                 device_version: str) -> RenderResult:
    """The RenderResult of a plain render's pass loop, with its run record."""
    t = out.tally
    done = t.end if t.passes else int(start_sample)
    meta = run_record(scene, spec, options, spp_done=done, spp_requested=spp, seed=seed,
                      pass_size=pass_size, partial=out.partial, start_sample=start_sample,
                      wall=wall, kernel_seconds=t.kernel_seconds,
                      compile_seconds=compile_seconds, bvh_seconds=bvh_seconds,
                      shadow_rays=t.shadow_rays, shadow_rays_blocked=t.shadow_rays_blocked,
                      dropped=t.dropped, nonfinite=acc.nonfinite,
                      device=device, device_version=device_version)
    h, w = scene.sensor.height, scene.sensor.width
    return RenderResult(acc.mean().reshape(h, w, 3), acc.variance_of_mean().reshape(h, w, 3),
                        acc.count.reshape(h, w), meta, accumulator=acc)


def run_record(scene: Scene, spec, options: RenderOptions, *, spp_done: int, spp_requested: int,
               seed: int, pass_size: int, partial: bool, start_sample: int, wall: float,
               kernel_seconds: float, compile_seconds: float, bvh_seconds: float,
               shadow_rays: int, dropped: dict, nonfinite: int, device: str,
               shadow_rays_blocked: int = 0,
               device_version: str) -> dict:
    """The run record of a render (JSON, and EXR attributes), whichever process rendered it."""
    w, h = scene.sensor.width, scene.sensor.height
    samples_total = (spp_done - start_sample) * w * h
    return {
        "scene": scene.path or "<memory>",
        "estimator": options.estimator,
        "integrator": next(d[11:].lower() for d in spec.defines if d.startswith("INTEGRATOR_")),
        "mis": spec.has("MIS"),
        "options": options.as_dict(),
        "notes": list(spec.notes),
        "spp": spp_done,
        "spp_requested": spp_requested,
        "seed": seed,
        "pass_size": pass_size,
        "partial": partial,
        "resumed_at": int(start_sample),
        "seconds": wall,
        "wall_seconds": wall,
        "kernel_seconds": kernel_seconds,
        "compile_seconds": compile_seconds,
        "bvh_seconds": bvh_seconds,
        "samples_per_second": samples_total / wall if wall > 0 else 0.0,
        **shadow_ray_record(shadow_rays, shadow_rays_blocked, wall),
        "nonfinite_samples": nonfinite,
        "dropped_light_samples": sum(dropped.values()),
        **dropped,
        "device": device,
        "device_version": device_version,
        "defines": " ".join(spec.options),
        "kernel_cache_key": spec.cache_key(),
        "num_lights": len(scene.lights),
        "num_triangles": scene.num_triangles,
        "skipped_degenerate_triangles": scene.skipped_degenerate,
        "width": w,
        "height": h,
        "version": __version__,
        "host": platform.node(),
    }
