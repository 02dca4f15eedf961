"""The Python face of manylights: load a scene, render it, compare estimators, map variance.

Each function is a thin layer over the modules that do the work (manylights.scene,
manylights.renderer, manylights.selective, manylights.analysis), with the keywords of the
command line's flags; the command line is a thin layer over these. Nothing here writes a
file unless asked."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manylights.errors import ManylightsError


def load(path, /, **defines):
    """The Scene of a Mitsuba 3 XML file; `defines` set its $name parameters as `-D
    name=value` does (values are given as text; True and False as 'true' and 'false')."""
    from manylights.scene.mitsuba_xml import load_scene
    text = {k: (("true" if v else "false") if isinstance(v, bool) else str(v))
            for k, v in defines.items()}
    return load_scene(path, text)


def options(estimator: str = "tree", *, integrator: str | None = None,
            max_depth: int | None = None, mis: bool = True, shadow_rays: int = 1,
            candidates: int = 8, ris_source: str = "power"):
    """The RenderOptions of these keywords (those of `manylights render`'s flags), checked."""
    from manylights.renderer.options import RenderOptions
    if isinstance(mis, str):
        if mis not in ("on", "off"):
            raise ManylightsError(f"mis must be True, False, 'on' or 'off' (got {mis!r})")
        mis = mis == "on"
    return RenderOptions(estimator=estimator, integrator=integrator, max_depth=max_depth,
                         mis=bool(mis), shadow_rays=shadow_rays, candidates=candidates,
                         ris_source=ris_source).validate()


@dataclass
class Result:
    """A render: `rgb` (H, W, 3) mean radiance, `variance` (H, W, 3) variance of the pixel
    mean, `samples` (H, W) samples per pixel, `record` the run record (what the JSON file
    holds), `region` the (H, W) region map of a selective or adaptive render, else None."""
    rgb: np.ndarray
    variance: np.ndarray
    samples: np.ndarray
    record: dict
    region: np.ndarray | None = None
    # What the renderer returned (its float64 accumulators, the regions' records).
    raw: object = field(default=None, repr=False, compare=False)

    @property
    def partial(self) -> bool:
        """True where the render was stopped (should_stop) before all its samples."""
        return bool(self.record.get("partial", False))

    def write(self, path, exposure: float = 0.0, overlay: bool = False) -> Path:
        """Write the image as the command line does, by the file's extension: `.exr` (mean,
        variance and samples channels, the record as attributes, the region map where there
        is one), `.png` (an sRGB preview, `exposure` in stops, region borders drawn with
        `overlay`) or `.json` (the run record). Returns the path."""
        from manylights.renderer.output import write_exr, write_json, write_png
        path = Path(path)
        kind = path.suffix.lower()
        if kind == ".exr":
            if self.region is not None:
                from manylights.selective.records import region_attributes
                write_exr(path, self.raw, {"region": self.region}, region_attributes(self.raw))
            else:
                write_exr(path, self.raw)
        elif kind == ".png":
            write_png(path, self.preview(exposure, overlay), exposure, self._png_metadata())
        elif kind == ".json":
            write_json(path, self.record)
        else:
            raise ManylightsError(f"{path}: write .exr, .png or .json (not '{path.suffix}')")
        return path

    def preview(self, exposure: float = 0.0, overlay: bool = False) -> np.ndarray:
        """The linear RGB that the PNG shows (with region borders drawn where asked)."""
        if not overlay:
            return self.rgb
        if self.region is None:
            raise ManylightsError("overlay draws region borders: only a render with regions "
                                  "or adaptive sampling has them")
        from manylights.selective.maps import overlay_borders
        return overlay_borders(self.rgb, self.region, exposure)

    def _png_metadata(self) -> dict:
        return {f"manylights:{k}": self.record[k] for k in ("scene", "estimator", "spp", "seed")
                if k in self.record}

    def _repr_png_(self) -> bytes:
        """The sRGB preview as PNG bytes, for notebooks."""
        from manylights.renderer.output import write_png
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "preview.png"
            write_png(p, self.rgb, 0.0, self._png_metadata())
            return p.read_bytes()

    def __repr__(self) -> str:
        h, w = self.samples.shape
        state = ", partial" if self.partial else ""
        return (f"Result({w}x{h}, {self.record.get('estimator')}, "
                f"{self.record.get('spp')} spp{state})")


def _as_scene(scene):
    if isinstance(scene, (str, os.PathLike)):
        return load(scene)
    return scene


_OPTION_DEFAULTS = dict(integrator=None, max_depth=None, mis=True, shadow_rays=1, candidates=8,
                        ris_source="power")


def render(scene, /, estimator="tree", spp: int | None = 16, seed: int = 0, *,
           integrator: str | None = None, max_depth: int | None = None, mis: bool = True,
           candidates: int = 8, ris_source: str = "power", shadow_rays: int = 1,
           regions=None, adaptive: float | None = None, pilot_spp: int = 8,
           time_budget: float | None = None,
           device: str | None = None, progress: bool = False, pass_size: int | None = None,
           cluster: str | None = None, should_stop=None, accumulator=None,
           start_sample: int = 0) -> Result:
    """Render `scene` (a Scene, or a scene file) with `estimator` (a name, or a RenderOptions
    standing for all the option keywords) at `spp` samples per pixel (None: the scene's).
    The keywords are `manylights render`'s flags:

    - integrator, max_depth, mis, candidates, ris_source, shadow_rays: the render options;
    - regions: a selective render's plan (a Plan, or a plan file), its regions' defaults
      being these options and spp;
    - adaptive: a target relative error; after a pilot of `pilot_spp` samples, pixels above
      it get more, up to `spp`; time_budget: seconds it may render for (start-up apart);
    - device: an OpenCL device whose 'platform: name' contains this; progress: a progress
      bar; pass_size: samples per pixel per pass; cluster: 'local[:N]' or 'tcp://HOST:PORT'
      to render the passes on a Dask cluster (plain renders only);
    - should_stop: asked after every pass; True ends the render there, marked partial;
    - accumulator, start_sample: continue a partial plain render's float64 accumulators
      (Result.raw.accumulator) from that sample on; the image is the uninterrupted one's.
    """
    given = dict(integrator=integrator, max_depth=max_depth, mis=mis, shadow_rays=shadow_rays,
                 candidates=candidates, ris_source=ris_source)
    from manylights.renderer.options import RenderOptions
    if isinstance(estimator, RenderOptions):
        changed = sorted(k for k, v in given.items() if v != _OPTION_DEFAULTS[k])
        if changed:
            raise ManylightsError(f"give the options as a RenderOptions or as keywords, not "
                                  f"both ({', '.join(changed)})")
        opts = estimator.validate()
    else:
        opts = options(estimator, **given)
    scene = _as_scene(scene)
    if regions is not None and adaptive is not None:
        raise ManylightsError("give regions or adaptive, not both")
    if (regions is not None or adaptive is not None) and (cluster or accumulator is not None):
        raise ManylightsError("cluster and accumulator render plain renders only (not regions "
                              "or adaptive)")
    common = dict(seed=seed, device=device, progress=progress, should_stop=should_stop,
                  pass_size=pass_size)
    region = None
    if regions is not None:
        from manylights.selective.render import render_selective
        out = render_selective(scene, regions, spp=spp, options=opts, **common)
        region = out.region
    elif adaptive is not None:
        from manylights.selective.adaptive import render_adaptive
        out = render_adaptive(scene, adaptive, opts, pilot_spp=pilot_spp, max_spp=spp,
                              time_budget=time_budget, **common)
        region = out.region
    elif cluster:
        from manylights.renderer.distributed import render_distributed
        out = render_distributed(scene, opts, spp=spp, cluster=cluster,
                                 accumulator=accumulator, start_sample=start_sample, **common)
    else:
        from manylights.renderer.loop import render as render_plain
        out = render_plain(scene, opts, spp=spp, accumulator=accumulator,
                           start_sample=start_sample, **common)
    return Result(out.mean, out.variance, out.samples, out.metadata, region, out)
