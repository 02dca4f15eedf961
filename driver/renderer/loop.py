"""The pass loop of a plain render: passes of samples in sample order, merged in float64,
with progress and interruption, and the run record.

A pass is (seed, first sample index, sample count, pixel list): any process holding the
scene can render any pass, and the result depends only on those numbers.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field

import numpy as np

from manylights import __version__
from manylights.errors import ManylightsError
from manylights.renderer.accumulate import Accumulator
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import COUNTERS, DeviceSums, Renderer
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
    spp = scene.sensor.spp if spp is None else int(spp)
    if spp < 1:
        raise ManylightsError(f"spp must be at least 1 (got {spp})")
    if spp > 2**32:  # sample indices are 32-bit: fail now, not after 2^32 samples
        raise ManylightsError(f"spp must be at most 2^32 = {2**32} (got {spp})")
    r = renderer or Renderer(scene, options, device)
    k = pass_size or r.default_pass_size()
    if accumulator is None:
        if start_sample != 0:
            raise ManylightsError("resuming at a sample index needs the accumulators")
        acc = Accumulator(r.num_pixels)
    else:
        acc = accumulator
        if acc.num_pixels != r.num_pixels or not 0 <= start_sample < spp:
            raise ManylightsError(f"cannot resume: {acc.num_pixels} pixels, next sample "
                                  f"{start_sample}, for a {r.num_pixels}-pixel render of {spp} spp")
    bar = Progress(spp, enabled=progress)
    kernel_seconds = 0.0
    shadow_rays = 0
    dropped = dict.fromkeys(COUNTERS[1:], 0)
    done = int(start_sample)
    partial = False
    if device_sums is None:
        device_sums = r.sums_kernel is not None
    elif device_sums and r.sums_kernel is None:
        raise ManylightsError(f"{r.device_info} has no double precision for device sums")
    sums = DeviceSums(r, acc) if device_sums else None
    while done < spp:
        count = min(k, spp - done)
        if sums is not None:
            res = r.run_pass_sums(sums, seed, done, count)
        else:
            res = r.run_pass(seed, done, count)
            acc.add(res.samples)
        kernel_seconds += res.kernel_seconds
        shadow_rays += res.shadow_rays
        for name, v in res.dropped.items():
            dropped[name] += v
        done += count
        elapsed = time.perf_counter() - wall0
        bar.update(done, done * r.num_pixels / max(elapsed, 1e-9))
        if done < spp and should_stop is not None and should_stop():
            partial = True
            break
    if sums is not None:
        sums.read_back()
    wall = time.perf_counter() - wall0
    bar.close()
    h, w = r.height, r.width
    meta = run_record(scene, r.spec, r.options, spp_done=done, spp_requested=spp, seed=seed,
                      pass_size=k, partial=partial, start_sample=start_sample, wall=wall,
                      kernel_seconds=kernel_seconds, compile_seconds=r.compile_seconds,
                      bvh_seconds=r.bvh_seconds, shadow_rays=shadow_rays, dropped=dropped,
                      nonfinite=acc.nonfinite, device=str(r.device_info),
                      device_version=r.device_info.version)
    return RenderResult(acc.mean().reshape(h, w, 3), acc.variance_of_mean().reshape(h, w, 3),
                        acc.count.reshape(h, w), meta, accumulator=acc)


def run_record(scene: Scene, spec, options: RenderOptions, *, spp_done: int, spp_requested: int,
               seed: int, pass_size: int, partial: bool, start_sample: int, wall: float,
               kernel_seconds: float, compile_seconds: float, bvh_seconds: float,
               shadow_rays: int, dropped: dict, nonfinite: int, device: str,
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
        "shadow_rays": shadow_rays,
        "shadow_rays_per_second": shadow_rays / wall if wall > 0 else 0.0,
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
