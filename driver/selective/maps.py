"""Region maps: which region each pixel of an image is in, as an H x W array of small
integer ids (uint8, or uint16 past 255 ids), and the image filters that make and show them.

Maps come from
- shapes (`ShapesMap`): rectangles and discs with rings around a gaze point, painted in
  order over a background id, in pixels or in fractions of the image;
- a mask image in any format OpenImageIO reads (`MaskMap`, `read_mask`): grey values that
  are small integers (0..63) are the ids themselves; otherwise every distinct colour is a
  region, its id its rank in the sorted list of colours (so black, then darker, then white,
  ...); `ids = "values"` or `"palette"` forces one reading;
- a relative-variance image (`variance_map`): its quantiles cut the image into k regions,
  the lowest error first (a pilot render gives it: manylights.selective.pilot);
- an explicit numpy array (`check_map`).

Image coordinates: x to the right, y down, pixel (x, y) covers [x, x+1) x [y, y+1) and is
tested at its centre; a fraction is of the width (x) or the height (y, and radii).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from manylights.errors import ManylightsError
from manylights.selective.allocation import image_tile_order

MAX_REGION_ID = 65535
# Grey mask values up to this are read as region ids; above it a mask is a palette.
MAX_DIRECT_GREY = 63
# The constant of the relMSE denominator (DESIGN.md, "Measuring"), shared by the error
# estimate that drives variance maps and adaptive sampling.
REL_EPSILON = 1e-2
UNITS = ("fraction", "pixels")
MASK_MODES = ("auto", "values", "palette")


@dataclass(frozen=True)
class Rect:
    """Pixels whose centre lies in [x0, x1) x [y0, y1) get `id`."""
    x0: float
    y0: float
    x1: float
    y1: float
    id: int
    units: str | None = None   # "fraction" or "pixels"; None: the map's


@dataclass(frozen=True)
class Disc:
    """Rings around a gaze point: a pixel whose centre is at distance d from `center` gets
    ids[i] for the first i with d < radii[i]; beyond the last radius it is left as it was.
    Radii in pixels or fractions of the image height."""
    center: tuple[float, float]
    radii: tuple[float, ...]
    ids: tuple[int, ...]
    units: str | None = None


@dataclass(frozen=True)
class ShapesMap:
    shapes: tuple = ()
    background: int = 0
    units: str = "fraction"


@dataclass(frozen=True)
class MaskMap:
    path: str
    ids: str = "auto"          # "auto", "values" or "palette"


def id_dtype(max_id: int):
    return np.uint8 if max_id <= 255 else np.uint16


def check_map(ids, width: int, height: int, where: str = "region map") -> np.ndarray:
    """An explicit map as uint8/uint16 ids, checked: H x W, integer, 0..65535."""
    a = np.asarray(ids)
    if a.ndim != 2 or a.shape != (height, width):
        got = f"{a.shape[1]}x{a.shape[0]}" if a.ndim == 2 else f"of shape {a.shape}"
        raise ManylightsError(f"{where}: the map is {got} pixels, the image is {width}x{height}")
    if a.dtype.kind == "f":
        if not np.all(np.isfinite(a)) or not np.array_equal(a, np.round(a)):
            raise ManylightsError(f"{where}: region ids must be integers")
    elif a.dtype.kind not in "iub":
        raise ManylightsError(f"{where}: region ids must be integers (got {a.dtype})")
    if a.size and (a.min() < 0 or a.max() > MAX_REGION_ID):
        raise ManylightsError(f"{where}: region ids must be in 0..{MAX_REGION_ID}")
    top = int(a.max()) if a.size else 0
    return np.ascontiguousarray(a, dtype=id_dtype(top))


def _pixel_centres(width: int, height: int):
    y, x = np.mgrid[0:height, 0:width]
    return x + 0.5, y + 0.5


def shapes_map(m: ShapesMap, width: int, height: int) -> np.ndarray:
    """Paint the shapes in order over the background."""
    top = max([m.background] + [i for s in m.shapes
                                for i in (s.ids if isinstance(s, Disc) else (s.id,))])
    ids = np.full((height, width), m.background, id_dtype(top))
    cx, cy = _pixel_centres(width, height)
    for s in m.shapes:
        frac = (s.units or m.units) == "fraction"
        sx, sy = (width, height) if frac else (1, 1)
        if isinstance(s, Disc):
            d = np.hypot(cx - s.center[0] * sx, cy - s.center[1] * sy)
            done = np.zeros(ids.shape, bool)
            for r, i in zip(s.radii, s.ids):
                inside = (d < r * sy) & ~done
                ids[inside] = i
                done |= inside
        else:
            inside = ((cx >= s.x0 * sx) & (cx < s.x1 * sx) & (cy >= s.y0 * sy) & (cy < s.y1 * sy))
            ids[inside] = s.id
    return ids


def rect_map(width: int, height: int, rects, background: int = 0,
             units: str = "fraction") -> np.ndarray:
    """`rects`: (x0, y0, x1, y1, id) tuples, painted in order."""
    return shapes_map(ShapesMap(tuple(Rect(*r) for r in rects), background, units), width, height)


def foveated_map(width: int, height: int, center=(0.5, 0.5), radii=(0.15, 0.3, 0.5),
                 ids=None, background=None, units: str = "fraction") -> np.ndarray:
    """Rings of eccentricity around a gaze point: ids 0, 1, ... from the centre out, and
    len(radii) (or `background`) beyond the last ring."""
    ids = tuple(range(len(radii))) if ids is None else tuple(ids)
    background = len(radii) if background is None else background
    return shapes_map(ShapesMap((Disc(tuple(center), tuple(radii), ids),), background, units),
                      width, height)


def read_mask(path, width: int, height: int, mode: str = "auto",
              where: str | None = None) -> np.ndarray:
    """A mask image as region ids (see the module's docstring for how values become ids)."""
    import OpenImageIO as oiio
    where = where or str(path)
    if mode not in MASK_MODES:
        raise ManylightsError(f"{where}: ids are read as {', '.join(MASK_MODES)} (got '{mode}')")
    inp = oiio.ImageInput.open(os.fspath(path))
    if inp is None:
        raise ManylightsError(f"{where}: cannot read {path} ({oiio.geterror().strip()})")
    try:
        spec = inp.spec()
        if (spec.width, spec.height) != (width, height):
            raise ManylightsError(f"{where}: {path} is {spec.width}x{spec.height} pixels, "
                                  f"the image is {width}x{height}")
        fmt = spec.format if spec.format in (oiio.UINT8, oiio.UINT16, oiio.UINT32) else oiio.FLOAT
        data = inp.read_image(fmt)
    finally:
        inp.close()
    if data is None:
        raise ManylightsError(f"{where}: cannot read the pixels of {path}")
    data = np.asarray(data).reshape(height, width, spec.nchannels)
    names = list(spec.channelnames)
    keep = [i for i, n in enumerate(names) if n.upper() not in ("A", "ALPHA")] or [0]
    data = data[..., keep[:3]]
    if data.dtype.kind == "f" and not np.all(np.isfinite(data)):
        raise ManylightsError(f"{where}: {path} has non-finite values")
    grey = data.shape[2] == 1 or all(np.array_equal(data[..., 0], data[..., c])
                                     for c in range(1, data.shape[2]))
    g = data[..., 0]
    integral = grey and np.array_equal(g, np.round(g)) and g.min() >= 0
    if mode == "values" or (mode == "auto" and integral and g.max() <= MAX_DIRECT_GREY):
        if not integral or g.max() > MAX_REGION_ID:
            raise ManylightsError(f"{where}: {path}: ids read as values must be grey integers "
                                  f"in 0..{MAX_REGION_ID}")
        return check_map(g.astype(np.int64), width, height, where)
    colours, inverse = np.unique(data.reshape(-1, data.shape[2]), axis=0, return_inverse=True)
    if len(colours) > MAX_REGION_ID + 1:
        raise ManylightsError(f"{where}: {path} has more than {MAX_REGION_ID + 1} colours")
    return inverse.reshape(height, width).astype(id_dtype(len(colours) - 1))


def relative_variance(mean: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """Per pixel, the mean over channels of variance of the mean / (mean^2 + 1e-2): the
    pixel's expected contribution to relMSE (DESIGN.md), estimated from the render itself.
    Its square root is the relative error adaptive sampling compares with its target."""
    return (variance / (mean * mean + REL_EPSILON)).mean(axis=-1)


def box_filter(a: np.ndarray, radius: int) -> np.ndarray:
    """Mean over the (2r+1)^2 neighbourhood, the image edge clamped."""
    if radius <= 0:
        return a
    p = np.pad(a, radius, mode="edge")
    c = p.cumsum(0).cumsum(1)
    c = np.pad(c, ((1, 0), (1, 0)))
    k = 2 * radius + 1
    h, w = a.shape
    s = c[k:k + h, k:k + w] - c[:h, k:k + w] - c[k:k + h, :w] + c[:h, :w]
    return s / (k * k)


def held_out_mean(a: np.ndarray, radius: int, valid: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the mean of `a` over its (2 radius + 1)^2 neighbourhood without the pixel
    itself, over the pixels where `valid` (default all); also how many pixels each mean is
    over (0: none, the mean is then 0). What held-out decisions see of a pixel: its
    neighbours, never its own samples."""
    a = np.asarray(a, np.float64)
    h, w = a.shape
    ok = np.ones((h, w), bool) if valid is None else np.asarray(valid, bool)
    if radius <= 0:
        return np.zeros((h, w)), np.zeros((h, w), np.int64)
    # The neighbours added one offset at a time, never the pixel: its own value takes no
    # part in its mean, not even as a rounding error of a sum it was subtracted from.
    r = radius
    v = np.pad(np.where(ok, a, 0.0), r)
    n = np.pad(ok.astype(np.int64), r)
    total = np.zeros((h, w))
    count = np.zeros((h, w), np.int64)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy or dx:
                total += v[r + dy:r + dy + h, r + dx:r + dx + w]
                count += n[r + dy:r + dy + h, r + dx:r + dx + w]
    mean = np.divide(total, count, out=np.zeros((h, w)), where=count > 0)
    return mean, count


def max_filter(a: np.ndarray, radius: int) -> np.ndarray:
    """Maximum over the (2r+1)^2 neighbourhood."""
    if radius <= 0:
        return a
    p = np.pad(a, radius, mode="edge")
    h, w = a.shape
    k = 2 * radius + 1
    return np.max([p[dy:dy + h, dx:dx + w] for dy in range(k) for dx in range(k)], axis=0)


def variance_map(relvar: np.ndarray, quantiles=(0.5, 0.9), smooth: int = 0) -> np.ndarray:
    """Region ids from a relative-variance image: pixels at or below the first quantile of
    the (box-smoothed) values are region 0, ..., above the last the highest region."""
    r = box_filter(np.asarray(relvar, np.float64), smooth)
    cuts = np.quantile(r, list(quantiles))
    return np.searchsorted(cuts, r, side="left").astype(id_dtype(len(quantiles)))


def region_borders(ids: np.ndarray) -> np.ndarray:
    """1-pixel lines where neighbouring ids differ: a pixel whose right or lower
    neighbour has another id."""
    b = np.zeros(ids.shape, bool)
    b[:, :-1] |= ids[:, :-1] != ids[:, 1:]
    b[:-1, :] |= ids[:-1, :] != ids[1:, :]
    return b


BORDER_COLOUR = (1.0, 1.0, 0.0)


def overlay_borders(rgb: np.ndarray, ids: np.ndarray, exposure: float = 0.0,
                    colour=BORDER_COLOUR) -> np.ndarray:
    """A copy of linear `rgb` with region borders in `colour`, scaled so that they show as
    that colour in a preview written with this exposure."""
    out = np.array(rgb, np.float64, copy=True)
    out[region_borders(ids)] = np.asarray(colour, np.float64) * 2.0 ** -exposure
    return out


def region_pixels(region_map: np.ndarray) -> dict[int, np.ndarray]:
    """Each id's pixel indices (uint32) in tile order (allocation.tile_order: a work-group
    covers a compact patch of the region), by one stable sort on (id, Morton code)."""
    h, w = region_map.shape
    order = image_tile_order(w, h)
    flat = region_map.ravel()[order]
    order = order[np.argsort(flat, kind="stable")]
    ids, starts = np.unique(region_map.ravel()[order], return_index=True)
    ends = list(starts[1:]) + [len(order)]
    return {int(i): np.ascontiguousarray(order[s:e]) for i, s, e in zip(ids, starts, ends)}
