"""What the viewer writes: its painted plan as a plan file (TOML) with the region ids in a
mask PNG beside it, the image as EXR, and the view as a scene file with the moved camera.

The plan file gives every region's options and spp in full, so that

    manylights render SCENE --regions NAME.toml --seed SEED

renders each region's pixels exactly as the viewer did, once the viewer has reached every
region's spp (the EXR's `samples` channel says how far it got)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from manylights.errors import ManylightsError
from manylights.renderer.loop import RenderResult
from manylights.renderer.output import atomic_path, write_exr, write_image
from manylights.selective.plan import OPTION_KEYS
from manylights.view.camera import Camera, write_view
from manylights.view.regions import RegionSettings

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def check_name(name) -> str:
    """An export's base name: letters, digits, '_', '-', '.', no folders."""
    if not isinstance(name, str) or not NAME.fullmatch(name) or ".." in name:
        raise ManylightsError(f"an export name is 1..64 letters, digits, '_', '-' or '.' "
                              f"(got {name!r})")
    return name


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)   # a JSON string is a TOML basic string
    raise TypeError(f"no TOML form for {v!r}")


def plan_toml(table: dict[int, RegionSettings], mask_name: str, header: list[str]) -> str:
    lines = [f"# {h}" for h in header]
    lines += ["", "[map]", f"mask = {_toml_value(mask_name)}", 'ids = "values"']
    for rid, s in sorted(table.items()):
        lines += ["", f"[region.{rid}]"]
        if s.name:
            lines.append(f"name = {_toml_value(s.name)}")
        lines.append(f"spp = {s.spp}")
        o = s.options
        for k in OPTION_KEYS:
            v = getattr(o, k)
            if v is not None:   # None: the scene file's (integrator, max_depth)
                lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def write_mask(path: Path, ids: np.ndarray) -> None:
    """Region ids as grey values of an 8-bit PNG (read back with ids = "values")."""
    import OpenImageIO as oiio
    if ids.size and int(ids.max()) > 255:
        raise ManylightsError("a mask PNG holds ids up to 255")
    write_image(str(path), np.ascontiguousarray(ids, np.uint8)[..., None], ("Y",), None,
                oiio.UINT8)


def export(out_dir: Path, name: str, *, scene_path: Path, ids: np.ndarray,
           table: dict[int, RegionSettings], mean: np.ndarray, variance: np.ndarray,
           samples: np.ndarray, seed: int, camera: Camera, converged: bool,
           record: dict) -> dict[str, Path]:
    """Write NAME.toml, NAME-mask.png and NAME.exr (and NAME.xml, the scene with this view,
    when the camera has moved) into `out_dir`; their paths by kind."""
    name = check_name(name)
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ManylightsError(f"{out_dir}: the export folder does not exist")
    paths = {"plan": out_dir / f"{name}.toml", "mask": out_dir / f"{name}-mask.png",
             "exr": out_dir / f"{name}.exr"}
    scene_arg = str(scene_path)
    if camera.moved:
        paths["view"] = out_dir / f"{name}.xml"
        if paths["view"].resolve() == Path(scene_path).resolve():
            raise ManylightsError(f"{paths['view']}: would overwrite the scene file")
        write_view(scene_path, camera, paths["view"])
        scene_arg = str(paths["view"])
    write_mask(paths["mask"], ids)
    header = ["Painted in `manylights view`: region ids are the grey values of the mask.",
              f"manylights render {scene_arg} --regions {paths['plan']} --seed {seed}",
              "renders each region as the viewer did" + (
                  "." if converged else " (the viewer had not yet reached every region's spp).")]
    text = plan_toml(table, paths["mask"].name, header)
    with atomic_path(paths["plan"]) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    estimators = "+".join(sorted({table[int(r)].options.estimator for r in np.unique(ids)}))
    meta = dict(record, estimator=estimators, seed=seed, partial=not converged,
                spp=int(samples.max()) if samples.size else 0)
    write_exr(paths["exr"], RenderResult(mean, variance, samples, meta),
              {"region": ids}, {"manylights:plan": paths["plan"].name})
    return paths
