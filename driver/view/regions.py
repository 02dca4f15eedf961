"""Painted regions: the region map the page paints (brush strokes and rectangles of region
ids), the table of each region's options and spp, and both as a selective-rendering Plan.

Region 0 is the background: every pixel not painted, with the options the viewer started
with (or chose since). A painted region starts as a copy of region 0's settings. Pixel (x, y)
covers [x, x+1) x [y, y+1) and is painted where its centre lies in the shape
(manylights.selective.maps's convention)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from manylights.errors import ManylightsError
from manylights.renderer.options import RenderOptions
from manylights.renderer.passloop import check_spp
from manylights.selective.plan import OPTION_KEYS, Plan, Region

# Ids the page can paint (the map is uint8 and so is the mask PNG).
MAX_REGIONS = 64
MAX_BRUSH_POINTS = 20000
OPTION_FIELDS = tuple(f.name for f in fields(RenderOptions))


@dataclass(frozen=True)
class RegionSettings:
    """What one region renders: its options, its samples per pixel, a name for the page."""
    options: RenderOptions
    spp: int
    name: str = ""

    def record(self) -> dict:
        return {"options": self.options.as_dict(), "spp": self.spp, "name": self.name}


def options_from(data, base: RenderOptions) -> RenderOptions:
    """`base` with the RenderOptions fields in the dict `data` (from the page), each checked
    for its type before RenderOptions checks its value."""
    if not isinstance(data, dict):
        raise ManylightsError("options must be an object of option fields")
    unknown = sorted(set(data) - set(OPTION_FIELDS))
    if unknown:
        raise ManylightsError(f"unknown option '{unknown[0]}' (known: {', '.join(OPTION_FIELDS)})")
    changes = {}
    for k, v in data.items():
        if k in ("estimator", "ris_source"):
            ok = isinstance(v, str)
        elif k == "integrator":
            ok = v is None or isinstance(v, str)
        elif k == "mis":
            ok = isinstance(v, bool)
        elif k == "max_depth":
            ok = v is None or _is_int(v)
        else:
            ok = _is_int(v)
        if not ok:
            raise ManylightsError(f"option {k}: wrong type ({type(v).__name__} {v!r})")
        changes[k] = v
    return replace(base, **changes).validate()


def spp_from(v) -> int:
    if not _is_int(v):
        raise ManylightsError(f"spp must be an integer (got {v!r})")
    return check_spp(v)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _number(v, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ManylightsError(f"{what} must be a finite number (got {v!r})")
    return float(v)


def check_region_id(rid) -> int:
    if not _is_int(rid) or not 0 <= rid < MAX_REGIONS:
        raise ManylightsError(f"a region id is an integer in 0..{MAX_REGIONS - 1} (got {rid!r})")
    return rid


def paint_rect(ids: np.ndarray, rid: int, x0, y0, x1, y1) -> np.ndarray:
    """A copy of `ids` with the pixels whose centre lies in the rectangle (corners in
    pixels, either order) set to `rid`."""
    x0, y0, x1, y1 = (_number(v, "a rectangle's corner") for v in (x0, y0, x1, y1))
    x0, x1 = sorted((x0, x1))
    y0, y1 = sorted((y0, y1))
    h, w = ids.shape
    # Pixel i's centre i + 0.5 lies in [a, b) for i in ceil(a - 0.5) .. ceil(b - 0.5) - 1.
    i0, i1 = (min(max(math.ceil(v - 0.5), 0), w) for v in (x0, x1))
    j0, j1 = (min(max(math.ceil(v - 0.5), 0), h) for v in (y0, y1))
    out = ids.copy()
    out[j0:j1, i0:i1] = rid
    return out


def paint_stroke(ids: np.ndarray, rid: int, points, radius) -> np.ndarray:
    """A copy of `ids` with the pixels whose centre is within `radius` pixels of the
    polyline through `points` ([[x, y], ...] in pixels) set to `rid`."""
    r = _number(radius, "the brush radius")
    if not 0 < r <= 4096:
        raise ManylightsError(f"the brush radius must be in (0, 4096] pixels (got {r})")
    if not isinstance(points, list) or not points or len(points) > MAX_BRUSH_POINTS:
        raise ManylightsError(f"a stroke is a list of 1..{MAX_BRUSH_POINTS} [x, y] points")
    pts = []
    for p in points:
        if not isinstance(p, list) or len(p) != 2:
            raise ManylightsError("a stroke's point is [x, y]")
        pts.append((_number(p[0], "a point's x"), _number(p[1], "a point's y")))
    pts = np.array(pts, np.float64)
    h, w = ids.shape
    out = ids.copy()
    segments = zip(pts, pts[1:]) if len(pts) > 1 else [(pts[0], pts[0])]
    for a, b in segments:
        lo = np.floor(np.minimum(a, b) - r).astype(int)
        hi = np.ceil(np.maximum(a, b) + r).astype(int)
        i0, j0 = max(lo[0], 0), max(lo[1], 0)
        i1, j1 = min(hi[0] + 1, w), min(hi[1] + 1, h)
        if i0 >= i1 or j0 >= j1:
            continue
        y, x = np.mgrid[j0:j1, i0:i1]
        cx, cy = x + 0.5, y + 0.5
        d = b - a
        len2 = float(d @ d)
        t = np.zeros_like(cx) if len2 == 0 else np.clip(((cx - a[0]) * d[0] + (cy - a[1]) * d[1])
                                                       / len2, 0.0, 1.0)
        dist2 = (cx - (a[0] + t * d[0])) ** 2 + (cy - (a[1] + t * d[1])) ** 2
        block = out[j0:j1, i0:i1]
        block[dist2 <= r * r] = rid
    return out


def plan_of(ids: np.ndarray, table: dict[int, RegionSettings]) -> Plan:
    """The Plan that renders this map and table: each region's options and spp given in
    full, so that it depends on no command-line flag."""
    return Plan([region_row(rid, s) for rid, s in sorted(table.items())], map=ids)


def region_row(rid: int, s: RegionSettings) -> Region:
    o = s.options
    return Region(rid, name=s.name or None, spp=s.spp, **{k: getattr(o, k) for k in OPTION_KEYS})
