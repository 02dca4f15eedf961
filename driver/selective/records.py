"""The result of a selective or adaptive render and its records: one per region (options,
spp, samples, seconds), and the run record of the whole image."""

from __future__ import annotations

import platform
from dataclasses import dataclass, field

import numpy as np

from manylights.version import __version__
from manylights.lights.registry import option_record
from manylights.renderer.accumulate import Accumulator
from manylights.renderer.loop import RenderResult
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.renderer.passloop import shadow_ray_record
from manylights.renderer.program import render_program_spec, resolve_integrator
from manylights.scene.model import Scene
from manylights.selective.allocation import allocation_gain, neyman_bound
from manylights.selective.maps import MaskMap, ShapesMap, relative_variance
from manylights.selective.plan import Plan, VarianceMap


@dataclass
class SelectiveResult(RenderResult):
    region: np.ndarray | None = None               # (H, W) region ids
    regions: list[dict] = field(default_factory=list)  # one record per region, by id


def options_record(scene: Scene, o: RenderOptions, spec=None) -> dict:
    """What a region's record says of its options and program."""
    spec = spec or render_program_spec(scene, o)
    integrator, depth = resolve_integrator(scene, o)
    return {"estimator": o.estimator, "integrator": integrator,
            "max_depth": depth if integrator == "path" else None,
            "mis": spec.has("MIS"), "shadow_rays": o.shadow_rays, **option_record(o),
            "defines": " ".join(spec.options), "kernel_cache_key": spec.cache_key()}


def jobs_record(jobs) -> dict:
    """The device seconds, wall seconds, shadow rays and passes of some jobs together."""
    return {"kernel_seconds": sum(j.tally.kernel_seconds for j in jobs),
            "seconds": sum(j.tally.seconds for j in jobs),
            "shadow_rays_traced": sum(j.tally.shadow_rays for j in jobs),
            "shadow_rays_blocked": sum(j.tally.shadow_rays_blocked for j in jobs),
            "passes": sum(j.tally.passes for j in jobs)}


def metadata(scene: Scene, ds: DeviceScene, renderers: list[Renderer], records: list[dict],
             acc: Accumulator, seed: int, wall: float, partial: bool, **extra) -> dict:
    """The run record of a selective or adaptive render, from its regions' records."""
    rendered = [r for r in records if r["kind"] == "render" and r["pixels"]]
    kernel = sum(r["kernel_seconds"] for r in records)
    rays = sum(r["shadow_rays_traced"] for r in records)
    blocked = sum(r.get("shadow_rays_blocked", 0) for r in records)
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
        **shadow_ray_record(rays, blocked, wall),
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


def map_source(plan: Plan) -> str:
    m = plan.map
    return {MaskMap: "mask", ShapesMap: "shapes", VarianceMap: "variance"}.get(
        type(m), "array" if m is not None else "none")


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


def allocation_record(records: list[dict], acc: Accumulator, groups: dict, pilot) -> dict | None:
    """What the allocation gained over a uniform one of the same samples' seconds, beside
    the most any allocation could (allocation.neyman_bound), in relMSE x time, over the
    rendered pixels with at least two samples: each pixel's per-sample relative variance
    from its own samples, its seconds per sample its region's (measured on its passes).
    Estimated from the render itself: noise in the per-pixel variances makes them look more
    unequal than they are, so the bound reads high (benchmarks/selective_benefit.py
    computes both from a long render instead). Meaningful as the brief bound for a plan of
    one estimator (`one_estimator`); with several, for the estimators as chosen."""
    rendered = [r for r in records if r["kind"] == "render" and r["pixels"]
                and r.get("seconds_per_sample")]
    if not rendered:
        return None
    px = np.concatenate([groups[r["id"]] for r in rendered])
    c = np.concatenate([np.full(r["pixels"], r["seconds_per_sample"]) for r in rendered])
    n = acc.count[px].astype(np.float64)
    mean, var = acc.mean_and_variance(px)
    a = relative_variance(mean, var) * n
    ok = n >= 2
    if not ok.any():
        return None
    bound = neyman_bound(a[ok], c[ok])
    gain = allocation_gain(a[ok], c[ok], n[ok])
    programs = {r["kernel_cache_key"] for r in rendered}
    return {"one_estimator": len(programs) == 1, "pixels": int(ok.sum()),
            "neyman_bound": bound, "allocation_gain": gain,
            "share_of_bound": gain / bound if bound > 0 else None,
            "saving": 1.0 - 1.0 / gain if gain > 0 else None,
            "bound_saving": 1.0 - 1.0 / bound if bound > 0 else None,
            "estimated_from": "this render's own per-pixel variances (the bound reads high)"}
