"""Selective rendering: the regions of one image rendered with their own estimator, options
and budget, and adaptive sampling that spends samples where the estimated error is.

Pixels are grouped by region before launch: each region's pixel list is one `run_pass`
call of one Renderer, so a work-group runs one estimator, and regions with the same
RenderOptions share that Renderer (one program per distinct options, built once and cached:
a new map never recompiles). All Renderers share one DeviceScene. Passes are interleaved
across regions, the least advanced region first, so the progress bar moves evenly.

A pixel's samples depend only on (seed, pixel, sample index) and are merged in sample
order, so every rendered pixel of a selective or adaptive render is bit for bit the same
pixel of a full render with its region's options, seed (+ the region's seed offset) and
final sample count.
"""

from __future__ import annotations

import math
import os
import platform
import time
from dataclasses import dataclass, field

import numpy as np

from . import __version__
from .accumulate import Accumulator
from .errors import ManylightsError
from .kernels import render_program_spec, resolve_integrator
from .options import RenderOptions
from .progress import Progress
from .regions import (MaskMap, Plan, ShapesMap, VarianceMap, box_filter, id_dtype, load_plan,
                      max_filter, relative_variance, variance_map)
from .render import DeviceScene, Renderer, RenderResult
from .scene import Scene


@dataclass
class SelectiveResult(RenderResult):
    region: np.ndarray | None = None               # (H, W) region ids
    regions: list[dict] = field(default_factory=list)  # one record per region, by id


class _Renderers:
    """One Renderer per distinct RenderOptions, all on one DeviceScene."""

    def __init__(self, scene: Scene, device_scene: DeviceScene):
        self.scene, self.ds = scene, device_scene
        self.by_options: dict[RenderOptions, Renderer] = {}

    def get(self, options: RenderOptions) -> Renderer:
        r = self.by_options.get(options)
        if r is None:
            r = self.by_options[options] = Renderer(self.scene, options, device_scene=self.ds)
        return r


@dataclass
class _Job:
    """A region being rendered: samples done .. spp - 1 of its pixels remain."""
    rid: int
    renderer: Renderer
    pixels: np.ndarray
    spp: int
    seed: int
    pass_size: int
    done: int = 0
    passes: int = 0
    kernel_seconds: float = 0.0
    seconds: float = 0.0
    shadow_rays: int = 0


def _as_options(options: RenderOptions | str | None) -> RenderOptions:
    if isinstance(options, str):
        options = RenderOptions(estimator=options)
    return (options or RenderOptions()).validate()


def _device_scene(scene: Scene, device, device_scene) -> DeviceScene:
    if device_scene is None:
        return DeviceScene(scene, device)
    if device_scene.scene is not scene:
        raise ManylightsError("device_scene holds another scene")
    return device_scene


def _run(job: _Job, count: int, acc: Accumulator) -> int:
    t0 = time.perf_counter()
    res = job.renderer.run_pass(job.seed, job.done, count, job.pixels)
    acc.add(res.samples, job.pixels)
    job.seconds += time.perf_counter() - t0
    job.kernel_seconds += res.kernel_seconds
    job.shadow_rays += res.shadow_rays
    job.done += count
    job.passes += 1
    return count * len(job.pixels)


def _render_jobs(jobs, acc: Accumulator, bar: Progress, wall0: float,
                 should_stop) -> tuple[bool, int]:
    """Interleave the jobs' passes, the least advanced first; (partial?, samples done)."""
    done_samples = 0
    while True:
        live = [j for j in jobs if j.done < j.spp]
        if not live:
            return False, done_samples
        j = min(live, key=lambda j: (j.done / j.spp, j.rid))
        done_samples += _run(j, min(j.pass_size, j.spp - j.done), acc)
        bar.update(done_samples, done_samples / max(time.perf_counter() - wall0, 1e-9))
        if should_stop is not None and should_stop() and any(j.done < j.spp for j in jobs):
            return True, done_samples


def _group(region_map: np.ndarray) -> dict[int, np.ndarray]:
    """Each id's pixel indices (ascending, uint32), by one stable sort."""
    flat = region_map.ravel()
    order = np.argsort(flat, kind="stable").astype(np.uint32)
    ids, starts = np.unique(flat[order], return_index=True)
    ends = list(starts[1:]) + [len(order)]
    return {int(i): np.ascontiguousarray(order[s:e]) for i, s, e in zip(ids, starts, ends)}


def _options_record(scene: Scene, o: RenderOptions) -> dict:
    spec = render_program_spec(scene, o)
    integrator, depth = resolve_integrator(scene, o)
    return {"estimator": o.estimator, "integrator": integrator,
            "max_depth": depth if integrator == "path" else None,
            "mis": spec.has("MIS"), "shadow_rays": o.shadow_rays,
            "candidates": o.candidates if o.estimator == "ris" else None,
            "ris_source": o.ris_source if o.estimator == "ris" else None,
            "defines": " ".join(spec.options), "kernel_cache_key": spec.cache_key()}


def _metadata(scene: Scene, ds: DeviceScene, renderers: list[Renderer], records: list[dict],
              acc: Accumulator, seed: int, wall: float, partial: bool, **extra) -> dict:
    rendered = [r for r in records if r["kind"] == "render" and r["pixels"]]
    kernel = sum(r["kernel_seconds"] for r in records)
    rays = sum(r["shadow_rays_traced"] for r in records)
    samples = int(acc.count.sum())
    counts = acc.count
    h, w = scene.sensor.height, scene.sensor.width
    return {
        "scene": scene.path or "<memory>",
        "estimator": "+".join(sorted({r["estimator"] for r in rendered})) or "none",
        "integrator": "+".join(sorted({r["integrator"] for r in rendered})) or "none",
        "spp": int(counts.max()) if counts.size else 0,
        "spp_requested": max([r["spp_requested"] for r in rendered], default=0),
        "mean_spp": samples / max(counts.size, 1),
        "seed": seed,
        "partial": partial,
        "seconds": wall,
        "wall_seconds": wall,
        "kernel_seconds": kernel,
        "compile_seconds": sum(r.compile_seconds for r in renderers),
        "bvh_seconds": ds.bvh_seconds,
        "samples": samples,
        "samples_per_second": samples / wall if wall > 0 else 0.0,
        "shadow_rays": rays,
        "shadow_rays_per_second": rays / wall if wall > 0 else 0.0,
        "nonfinite_samples": acc.nonfinite,
        "device": str(ds.device_info),
        "device_version": ds.device_info.version,
        "defines": " | ".join(" ".join(r.spec.options) for r in renderers),
        "kernel_cache_key": ",".join(r.spec.cache_key() for r in renderers),
        "programs": len(renderers),
        "num_lights": len(scene.lights),
        "num_triangles": scene.num_triangles,
        "width": w,
        "height": h,
        "version": __version__,
        "host": platform.node(),
        "regions": records,
        **extra,
    }


def _auto_spp(plan: Plan, groups, per_sample_relvar, fixed_cost: int, floors: dict,
              reused: dict, num_pixels: int) -> tuple[dict[int, int], str | None]:
    """spp of the "auto" regions: n_j = max(floor_j, c sqrt(mean a over region j)), a the
    pilot's per-sample relative variance (the allocation that minimises relMSE for a given
    number of samples), with c the largest for which all samples rendered, pilot included,
    fit in budget x pixels."""
    auto = [rid for rid, r in plan.regions.items()
            if r.spp == "auto" and rid in groups and not r.constant]
    if not auto:
        return {}, None
    size = {rid: len(groups[rid]) for rid in auto}
    root = {rid: math.sqrt(max(float(per_sample_relvar[groups[rid]].mean()), 0.0))
            for rid in auto}
    left = plan.budget * num_pixels - fixed_cost

    def alloc(c):
        return {rid: max(floors[rid], int(round(c * root[rid]))) for rid in auto}

    def cost(n):
        return sum(size[rid] * (n[rid] - reused[rid]) for rid in auto)

    if cost(alloc(0.0)) > left or max(root.values()) == 0.0:
        note = None if max(root.values()) == 0.0 else \
            f"budget {plan.budget} is below what the pilot and the fixed regions take"
        return alloc(0.0), note
    lo, hi = 0.0, 1.0
    while cost(alloc(hi)) <= left and hi < 1e12:
        lo, hi = hi, hi * 2
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cost(alloc(mid)) <= left else (lo, mid)
    return alloc(lo), None


def render_selective(scene: Scene, plan: Plan | str | os.PathLike, seed: int = 0,
                     device: str | None = None, progress: bool = False, should_stop=None, *,
                     spp: int | None = None, options: RenderOptions | str | None = None,
                     pass_size: int | None = None,
                     device_scene: DeviceScene | None = None) -> SelectiveResult:
    """Render `plan` (a Plan or a plan file). Regions inherit `options` (default
    RenderOptions()) and `spp` (default: the scene's) for what they leave unset.
    `should_stop()` is asked after every pass; yes ends the render there, marked partial."""
    wall0 = time.perf_counter()
    if not isinstance(plan, Plan):
        plan = load_plan(plan)
    base = _as_options(options)
    default_spp = scene.sensor.spp if spp is None else int(spp)
    if default_spp < 1:
        raise ManylightsError(f"spp must be at least 1 (got {default_spp})")
    w, h = scene.sensor.width, scene.sensor.height
    num_pixels = w * h
    # Everything that can be checked without rendering is checked before the first pass.
    if not isinstance(plan.map, VarianceMap):
        region_map = plan.region_map(w, h)
    opts = {rid: r.options(base) for rid, r in plan.regions.items() if not r.constant}
    ds = _device_scene(scene, device, device_scene)
    renderers = _Renderers(scene, ds)
    acc = Accumulator(num_pixels)
    pilot_record = pilot_acc = popts = None
    done_samples = 0
    if isinstance(plan.map, VarianceMap):
        vm = plan.map
        popts = plan.default_options(base)
        if vm.estimator is not None:
            popts = popts.with_(estimator=vm.estimator)
        pr = renderers.get(popts.validate())
        pilot_acc = Accumulator(num_pixels)
        pj = _Job(-1, pr, pr.all_pixels, vm.pilot_spp, seed,
                  pass_size or pr.default_pass_size(num_pixels))
        bar = Progress(vm.pilot_spp * num_pixels, unit="pilot samples", enabled=progress)
        _, done_samples = _render_jobs([pj], pilot_acc, bar, wall0, None)
        bar.close()
        relvar = relative_variance(pilot_acc.mean(), pilot_acc.variance_of_mean())
        region_map = variance_map(relvar.reshape(h, w), vm.quantiles, vm.smooth)
        cuts = np.quantile(box_filter(relvar.reshape(h, w), vm.smooth), list(vm.quantiles))
        pilot_record = {"estimator": popts.estimator, "spp": vm.pilot_spp,
                        "samples": done_samples, "kernel_seconds": pj.kernel_seconds,
                        "seconds": pj.seconds, "shadow_rays_traced": pj.shadow_rays,
                        "quantiles": list(vm.quantiles), "smooth": vm.smooth,
                        "thresholds": [float(t) for t in cuts]}
    groups = _group(region_map)

    # Per region: spp, and whether the pilot's samples are this region's first samples.
    spp_of, reused, floors = {}, {}, {}
    for rid, r in plan.regions.items():
        if r.constant:
            continue
        reuse = (pilot_acc is not None and opts[rid] == popts and r.seed_offset == 0)
        n = default_spp if r.spp is None else r.spp
        if n != "auto":
            reuse = reuse and n >= plan.map.pilot_spp
        floors[rid] = plan.map.pilot_spp if reuse else 1
        reused[rid] = plan.map.pilot_spp if reuse else 0
        spp_of[rid] = n
    note = None
    if any(n == "auto" for n in spp_of.values()):
        fixed = done_samples + sum(len(groups.get(rid, ())) * (n - reused[rid])
                                   for rid, n in spp_of.items() if n != "auto")
        auto, note = _auto_spp(plan, groups, relvar * plan.map.pilot_spp, fixed, floors,
                               reused, num_pixels)
        spp_of.update(auto)
        for rid, n in spp_of.items():   # regions with no pixels
            if n == "auto":
                spp_of[rid] = floors[rid]

    jobs, records = [], []
    for rid in sorted(plan.regions):
        r = plan.regions[rid]
        pixels = groups.get(rid, np.zeros(0, np.uint32))
        rec = {"id": rid, "name": r.name, "pixels": int(len(pixels)),
               "kind": "constant" if r.constant else "render"}
        if r.constant:
            rec.update(color=[float(c) for c in r.color], spp=0, spp_requested=0, samples=0,
                       kernel_seconds=0.0, seconds=0.0, shadow_rays_traced=0, passes=0)
            records.append(rec)
            continue
        rec.update(_options_record(scene, opts[rid]))
        rec.update(spp_requested=int(spp_of[rid]), seed=(seed + r.seed_offset) % 2**32,
                   reused_pilot_spp=0)
        records.append(rec)
        if not len(pixels):
            continue   # no program is built for a region the map does not use
        rend = renderers.get(opts[rid])
        job = _Job(rid, rend, pixels, int(spp_of[rid]), rec["seed"],
                   pass_size or rend.default_pass_size(len(pixels)))
        if reused[rid]:
            for name in ("sum", "sum_sq", "count"):
                getattr(acc, name)[pixels] = getattr(pilot_acc, name)[pixels]
            job.done = rec["reused_pilot_spp"] = reused[rid]
        jobs.append(job)
    if pilot_acc is not None:
        acc.nonfinite += pilot_acc.nonfinite

    total = sum((j.spp - j.done) * len(j.pixels) for j in jobs)
    bar = Progress(total, unit="samples", enabled=progress)
    partial, _ = _render_jobs(jobs, acc, bar, time.perf_counter(), should_stop)
    bar.close()

    mean = acc.mean()
    var = acc.variance_of_mean()
    by_id = {j.rid: j for j in jobs}
    for rec in records:
        pixels = groups.get(rec["id"])
        if rec["kind"] == "constant":
            if pixels is not None:
                mean[pixels] = rec["color"]
                var[pixels] = 0.0
            continue
        j = by_id.get(rec["id"])
        rec.update(spp=j.done if j else rec["spp_requested"],
                   samples=int(acc.count[pixels].sum()) if j else 0,
                   kernel_seconds=j.kernel_seconds if j else 0.0,
                   seconds=j.seconds if j else 0.0,
                   shadow_rays_traced=j.shadow_rays if j else 0, passes=j.passes if j else 0)
    wall = time.perf_counter() - wall0
    meta = _metadata(scene, ds, list(renderers.by_options.values()), records, acc, seed, wall,
                     partial, plan=plan.name, map_source=_map_source(plan), pilot=pilot_record,
                     budget=plan.budget, notes=[note] if note else [])
    if pass_size is not None:
        meta["pass_size"] = pass_size
    # Samples rendered, as opposed to kept: the pilot's count once, in full.
    meta["rendered_samples"] = done_samples + sum((j.done - reused[j.rid]) * len(j.pixels)
                                                  for j in jobs)
    if pilot_record is not None:
        # The pilot's cost belongs to the whole image, not to a region.
        meta["kernel_seconds"] += pilot_record["kernel_seconds"]
        meta["shadow_rays"] += pilot_record["shadow_rays_traced"]
        meta["shadow_rays_per_second"] = meta["shadow_rays"] / wall if wall > 0 else 0.0
    return SelectiveResult(mean.reshape(h, w, 3), var.reshape(h, w, 3),
                           acc.count.reshape(h, w), meta, region=region_map, regions=records)


def _map_source(plan: Plan) -> str:
    m = plan.map
    return {MaskMap: "mask", ShapesMap: "shapes", VarianceMap: "variance"}.get(
        type(m), "array" if m is not None else "none")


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


def render_adaptive(scene: Scene, target: float, options: RenderOptions | str | None = None,
                    seed: int = 0, device: str | None = None, progress: bool = False,
                    should_stop=None, *, pilot_spp: int = 8, max_spp: int | None = None,
                    growth: float = 2.0, dilate: int = 1, pass_size: int | None = None,
                    device_scene: DeviceScene | None = None) -> SelectiveResult:
    """A pilot of `pilot_spp` samples per pixel, then rounds: the pixels whose
    `relative_error` is above `target` get more samples (their count times `growth`, at
    most `max_spp`, default the scene's), the others stop. Region k of the result is the
    pixels that stopped at the k-th sample count (`adaptive_levels`); `samples` holds each
    pixel's count. Each pixel equals the same pixel of a full render with its count."""
    wall0 = time.perf_counter()
    if not (isinstance(target, (int, float)) and math.isfinite(target) and target > 0):
        raise ManylightsError(f"the adaptive target must be a positive relative error (got {target})")
    max_spp = scene.sensor.spp if max_spp is None else int(max_spp)
    if pilot_spp < 2:
        raise ManylightsError(f"the pilot needs at least 2 samples per pixel (got {pilot_spp})")
    if max_spp < pilot_spp:
        raise ManylightsError(f"the maximum spp ({max_spp}) is below the pilot's ({pilot_spp})")
    if not growth > 1:
        raise ManylightsError(f"growth must be above 1 (got {growth})")
    options = _as_options(options)
    ds = _device_scene(scene, device, device_scene)
    rend = _Renderers(scene, ds).get(options)
    w, h = scene.sensor.width, scene.sensor.height
    num_pixels = w * h
    levels = adaptive_levels(pilot_spp, max_spp, growth)
    acc = Accumulator(num_pixels)
    level_of = np.zeros(num_pixels, id_dtype(len(levels) - 1))
    active = rend.all_pixels
    rounds = []
    bar = Progress(max_spp, unit="spp (max)", enabled=progress)
    partial = False
    done = 0
    for li, n in enumerate(levels):
        job = _Job(li, rend, active, n, seed, pass_size or rend.default_pass_size(len(active)),
                   done=done)
        t0 = time.perf_counter()
        stopped, _ = _render_jobs([job], acc, Progress(1, enabled=False), wall0, should_stop)
        level_of[active] = li
        rounds.append({"level": li, "spp_from": done, "spp_to": job.done,
                       "pixels": int(len(active)), "samples": (job.done - done) * len(active),
                       "kernel_seconds": job.kernel_seconds, "seconds": time.perf_counter() - t0,
                       "shadow_rays_traced": job.shadow_rays})
        done = job.done
        bar.update(done, acc.count.sum() / max(time.perf_counter() - wall0, 1e-9))
        if stopped:
            partial = True
            break
        if n == levels[-1]:
            break
        err = relative_error(acc.mean().reshape(h, w, 3), acc.variance_of_mean().reshape(h, w, 3),
                             dilate).ravel()
        active = np.ascontiguousarray(active[err[active] > target])
        if not len(active):
            break
        if should_stop is not None and should_stop():
            partial = True
            break
    bar.close()

    mean = acc.mean().reshape(h, w, 3)
    var = acc.variance_of_mean().reshape(h, w, 3)
    err = relative_error(mean, var, dilate)
    region_map = level_of.reshape(h, w)
    opts = _options_record(scene, rend.options)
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
    meta = _metadata(scene, ds, [rend], records, acc, seed, wall, partial,
                     adaptive={"target": target, "pilot_spp": pilot_spp, "max_spp": max_spp,
                               "growth": growth, "dilate": dilate, "levels": levels,
                               "rounds": rounds,
                               "converged_fraction": float((err <= target).mean())})
    meta["kernel_seconds"] = sum(r["kernel_seconds"] for r in rounds)
    meta["shadow_rays"] = sum(r["shadow_rays_traced"] for r in rounds)
    meta["shadow_rays_per_second"] = meta["shadow_rays"] / wall if wall > 0 else 0.0
    meta["rendered_samples"] = meta["samples"]
    if pass_size is not None:
        meta["pass_size"] = pass_size
    return SelectiveResult(mean, var, acc.count.reshape(h, w), meta, region=region_map,
                           regions=records)


def region_attributes(result: SelectiveResult) -> dict:
    """The per-region EXR attributes, `manylights:region.<id>.<key>`."""
    out = {}
    for rec in result.regions:
        for k, v in rec.items():
            if k == "id" or v is None:
                continue
            if isinstance(v, (list, tuple)):
                v = " ".join(f"{x:g}" for x in v)
            out[f"manylights:region.{rec['id']}.{k}"] = v
    return out
