"""Adaptive sampling: a pilot, then levels of sample counts, each pixel stopping at the
first level where its estimated relative error is at the target. Each level's pixels are
one job through the pass loop, continuing from the samples they have, so every pixel is
bit for bit the same pixel of a full render with its final count.

With a time budget the levels go on (up to max_spp) until the budget is spent: a level
whose pixels would take longer than the time left, at the seconds per sample measured so
far, renders only the pixels of highest error that fit, and a stop after any pass keeps the
render within about half a pass of the budget (manylights.selective.clock)."""

from __future__ import annotations

import math
import time

import numpy as np

from manylights.errors import ManylightsError
from manylights.renderer.accumulate import Accumulator
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene
from manylights.renderer.progress import Progress
from manylights.scene.model import Scene
from manylights.selective.clock import Clock
from manylights.selective.jobs import (Job, Renderers, as_options, device_scene_for,
                                       job_pass_size, render_jobs)
from manylights.selective.maps import id_dtype, max_filter, relative_variance
from manylights.selective.records import SelectiveResult, metadata, options_record


def relative_error(mean: np.ndarray, variance: np.ndarray, dilate: int = 1) -> np.ndarray:
    """Adaptive sampling's error estimate, (H, W): the square root of the largest
    `relative_variance` (mean over channels of variance of the mean / (mean^2 + 1e-2)) in
    the (2 dilate + 1)^2 neighbourhood. The neighbourhood keeps a pixel whose few samples
    happen to agree (say, all zero) from stopping while its neighbours are still noisy."""
    return np.sqrt(max_filter(relative_variance(mean, variance), dilate))


def adaptive_levels(pilot_spp: int, max_spp: int, growth: float) -> list[int]:
    levels = [min(pilot_spp, max_spp)]
    while levels[-1] < max_spp:
        levels.append(min(max_spp, max(levels[-1] + 1, int(math.ceil(levels[-1] * growth)))))
    return levels


# With a time budget and no max_spp, the levels may go this far (the budget ends them).
TIMED_MAX_SPP = 1 << 16


def _check(target, pilot_spp: int, max_spp: int, growth: float) -> None:
    if not (isinstance(target, (int, float)) and math.isfinite(target) and target > 0):
        raise ManylightsError(f"the adaptive target must be a positive relative error "
                              f"(got {target})")
    if pilot_spp < 2:
        raise ManylightsError(f"the pilot needs at least 2 samples per pixel (got {pilot_spp})")
    if max_spp < pilot_spp:
        raise ManylightsError(f"the maximum spp ({max_spp}) is below the pilot's ({pilot_spp})")
    if not growth > 1:
        raise ManylightsError(f"growth must be above 1 (got {growth})")


def render_adaptive(scene: Scene, target: float, options: RenderOptions | str | None = None,
                    seed: int = 0, device: str | None = None, progress: bool = False,
                    should_stop=None, *, pilot_spp: int = 8, max_spp: int | None = None,
                    growth: float = 2.0, dilate: int = 1, pass_size: int | None = None,
                    device_scene: DeviceScene | None = None,
                    time_budget: float | None = None) -> SelectiveResult:
    """A pilot of `pilot_spp` samples per pixel, then rounds: the pixels whose
    `relative_error` is above `target` get more samples (their count times `growth`, at
    most `max_spp`, default the scene's), the others stop. Region k of the result is the
    pixels that stopped at the k-th sample count (`adaptive_levels`); `samples` holds each
    pixel's count. Each pixel equals the same pixel of a full render with its count.
    `time_budget`: seconds of render time (start-up apart), spent as the module says; then
    max_spp defaults to TIMED_MAX_SPP."""
    wall0 = time.perf_counter()
    if time_budget is not None and not (isinstance(time_budget, (int, float))
                                        and math.isfinite(time_budget) and time_budget > 0):
        raise ManylightsError(f"the time budget must be a positive number of seconds "
                              f"(got {time_budget})")
    if max_spp is None:
        max_spp = scene.sensor.spp if time_budget is None else TIMED_MAX_SPP
    max_spp = int(max_spp)
    _check(target, pilot_spp, max_spp, growth)
    options = as_options(options)
    clock = Clock(time_budget)
    t0 = time.perf_counter()
    ds = device_scene_for(scene, device, device_scene)
    clock.add_startup(time.perf_counter() - t0)
    rend = Renderers(scene, ds, clock).get(options)
    clock.start()
    asked = []

    def user_stop():
        # Whether the caller asked to stop, as opposed to the budget.
        if should_stop is not None and should_stop():
            asked.append(True)
            return True
        return False
    stop = clock.stop_with(user_stop) if time_budget is not None else should_stop
    w, h = scene.sensor.width, scene.sensor.height
    num_pixels = w * h
    levels = adaptive_levels(pilot_spp, max_spp, growth)
    acc = Accumulator(num_pixels)
    level_of = np.zeros(num_pixels, id_dtype(len(levels) - 1))
    active = rend.all_pixels
    rounds = []
    bar = Progress(max_spp, unit="spp (max)", enabled=progress)
    partial = stopped_by_budget = False
    done = 0
    seconds_per_sample = 0.0
    err = None                   # each pixel's relative error, after the first level
    for li, n in enumerate(levels):
        if li and time_budget is not None:
            # The pixels of highest error that the time left can take to n samples.
            fit = int(clock.left() / max((n - done) * seconds_per_sample, 1e-12))
            if fit < len(active):
                worst = np.argsort(-err[active], kind="stable")[:max(fit, 0)]
                active = np.ascontiguousarray(np.sort(active[worst]))
                if not len(active):
                    stopped_by_budget = True
                    break
        size = clock.pass_size(len(active), seconds_per_sample,
                               job_pass_size(rend, active, pass_size))
        job = Job(li, rend, active, n, seed, size, start=done)
        out = render_jobs([job], acc, bar=bar, bar_at=done, bar_step=lambda p: p.count,
                          should_stop=stop)
        measured = sum(r["samples"] for r in rounds) + job.rendered()
        seconds_per_sample = (sum(r["seconds"] for r in rounds) + out.seconds) / max(measured, 1)
        level_of[active] = li
        rounds.append({"level": li, "spp_from": done, "spp_to": job.done,
                       "pixels": int(len(active)), "samples": job.rendered(),
                       "kernel_seconds": job.tally.kernel_seconds, "seconds": out.seconds,
                       "shadow_rays_traced": job.tally.shadow_rays})
        done = job.done
        if out.partial:
            partial = time_budget is None or bool(asked)
            stopped_by_budget = not partial
            break
        if n == levels[-1]:
            break
        err = relative_error(*(a.reshape(h, w, 3) for a in acc.mean_and_variance()),
                             dilate).ravel()
        active = np.ascontiguousarray(active[err[active] > target])
        if not len(active):
            break
        if should_stop is not None and should_stop():
            partial = True
            break
        if time_budget is not None and clock.left() <= 0:
            stopped_by_budget = True
            break
    bar.close()

    mean, var = (a.reshape(h, w, 3) for a in acc.mean_and_variance())
    err = relative_error(mean, var, dilate)
    region_map = level_of.reshape(h, w)
    opts = options_record(scene, rend.options, rend.spec)
    records = []
    for li, n in enumerate(levels[:len(rounds)]):
        pixels = int((level_of == li).sum())
        # A round's cost is shared by the pixels it rendered, those that stop later included.
        share = sum(r["kernel_seconds"] * pixels / r["pixels"] for r in rounds[:li + 1])
        wshare = sum(r["seconds"] * pixels / r["pixels"] for r in rounds[:li + 1])
        rays = sum(r["shadow_rays_traced"] * pixels // r["pixels"] for r in rounds[:li + 1])
        records.append({"id": li, "name": f"{n} spp", "kind": "render", "pixels": pixels,
                        **opts, "spp": rounds[li]["spp_to"], "spp_requested": n, "seed": seed,
                        "samples": int(acc.count[level_of == li].sum()),
                        "kernel_seconds": share, "seconds": wshare, "shadow_rays_traced": rays,
                        "passes": None})
    wall = time.perf_counter() - wall0
    meta = metadata(scene, ds, [rend], records, acc, seed, wall, partial,
                    adaptive={"target": target, "pilot_spp": pilot_spp, "max_spp": max_spp,
                              "growth": growth, "dilate": dilate, "levels": levels,
                              "rounds": rounds,
                              "converged_fraction": float((err <= target).mean())},
                    time={**clock.record(), "stopped_by_budget": stopped_by_budget})
    meta["kernel_seconds"] = sum(r["kernel_seconds"] for r in rounds)
    meta["shadow_rays"] = sum(r["shadow_rays_traced"] for r in rounds)
    meta["shadow_rays_per_second"] = meta["shadow_rays"] / wall if wall > 0 else 0.0
    meta["rendered_samples"] = meta["samples"]
    if pass_size is not None:
        meta["pass_size"] = pass_size
    return SelectiveResult(mean, var, acc.count.reshape(h, w), meta, region=region_map,
                           regions=records)
