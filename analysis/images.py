"""Reading and writing the analysis images (the I/O kept apart from the array functions).
Every file is written to a temporary name beside its target and renamed into place
(manylights.renderer.output.atomic_path)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from manylights.errors import ManylightsError
from manylights.renderer.output import atomic_path, read_exr, write_image


def write_channels_exr(path, channels: dict[str, np.ndarray], metadata: dict | None = None) -> None:
    """An EXR of named (H, W) float channels, in the given order, as float32."""
    import OpenImageIO as oiio
    names = list(channels)
    pixels = np.stack([np.asarray(channels[n], np.float32) for n in names], axis=-1)
    if not np.isfinite(pixels).all():
        bad = [n for n in names if not np.isfinite(channels[n]).all()]
        raise AssertionError(f"non-finite values in channels {bad} (a bug in manylights)")
    write_image(str(path), pixels, names, metadata or {}, oiio.FLOAT)


def write_csv(path, rows: list[dict], columns) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(columns)
            for r in rows:
                w.writerow(["" if r.get(c) is None else _csv_value(r.get(c)) for c in columns])


def _csv_value(v):
    if isinstance(v, float):
        return repr(v)
    return v


def write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")


def read_rgb_exr(path, width: int | None = None, height: int | None = None):
    """Read an image's R, G, B channels (by name, as any EXR has them) and, where it has
    them (a manylights EXR), variance.R/G/B: returns (rgb (H, W, 3) float64, variance or
    None, manylights metadata). A missing file, missing channels, a size other than
    width x height or a non-finite value is a ManylightsError naming the file."""
    if not Path(path).is_file():
        raise ManylightsError(f"{path}: reference image not found")
    channels, meta = read_exr(path)
    missing = [c for c in ("R", "G", "B") if c not in channels]
    if missing:
        raise ManylightsError(f"{path}: reference has no channel {', '.join(missing)} "
                              f"(it has {', '.join(channels) or 'none'})")
    rgb = np.stack([channels[c] for c in ("R", "G", "B")], axis=-1).astype(np.float64)
    h, w = rgb.shape[:2]
    if width is not None and height is not None and (w, h) != (width, height):
        raise ManylightsError(f"{path}: reference is {w}x{h} pixels but the scene renders "
                              f"{width}x{height}")
    bad = int((~np.isfinite(rgb)).sum())
    if bad:
        raise ManylightsError(f"{path}: reference has {bad} non-finite value(s) (NaN or Inf) "
                              f"in R, G, B")
    var = None
    vnames = ("variance.R", "variance.G", "variance.B")
    if all(c in channels for c in vnames):
        var = np.stack([channels[c] for c in vnames], axis=-1).astype(np.float64)
        if not np.isfinite(var).all():
            raise ManylightsError(f"{path}: reference has non-finite values in its variance "
                                  f"channels")
    return rgb, var, meta
