"""Plots as numpy uint8 RGB images, no plotting library needed: viridis false colour with a
colour bar and its numbers, a log-log line plot with legend and axis labels, and labelled
side-by-side image crops. Writing them is `manylights.analysis.images.write_png8`."""

from __future__ import annotations

import math

import numpy as np

from . import raster

# matplotlib's viridis at t = 0, 0.1, ..., 1 (its 256-entry table sampled), interpolated
# linearly between; the lightness of viridis rises monotonically with t.
VIRIDIS_POINTS = np.array([
    (0.267004, 0.004874, 0.329415),
    (0.282623, 0.140926, 0.457517),
    (0.253935, 0.265254, 0.529983),
    (0.206756, 0.371758, 0.553117),
    (0.163625, 0.471133, 0.558148),
    (0.127568, 0.566949, 0.550556),
    (0.134692, 0.658636, 0.517649),
    (0.266941, 0.748751, 0.440573),
    (0.477504, 0.821444, 0.318195),
    (0.741388, 0.873449, 0.149561),
    (0.993248, 0.906157, 0.143936),
])

# Curve colours (matplotlib's tab10) and markers, one per estimator.
PALETTE = np.array([
    (0x1f, 0x77, 0xb4), (0xff, 0x7f, 0x0e), (0x2c, 0xa0, 0x2c), (0xd6, 0x27, 0x28),
    (0x94, 0x67, 0xbd), (0x8c, 0x56, 0x4b), (0xe3, 0x77, 0xc2), (0x7f, 0x7f, 0x7f),
    (0xbc, 0xbd, 0x22), (0x17, 0xbe, 0xcf)]) / 255.0

NAN_COLOUR = (0.5, 0.5, 0.5)
INK = (0.0, 0.0, 0.0)
GRID = (0.88, 0.88, 0.88)


def viridis(t) -> np.ndarray:
    """t in [0, 1] (clipped; NaN -> grey) -> RGB floats in [0, 1], shape t.shape + (3,)."""
    t = np.asarray(t, np.float64)
    bad = ~np.isfinite(t)
    x = np.clip(np.where(bad, 0.0, t), 0.0, 1.0) * (len(VIRIDIS_POINTS) - 1)
    i = np.minimum(np.floor(x).astype(np.int64), len(VIRIDIS_POINTS) - 2)
    f = (x - i)[..., None]
    out = VIRIDIS_POINTS[i] * (1.0 - f) + VIRIDIS_POINTS[i + 1] * f
    out[bad] = NAN_COLOUR
    return out


def format_number(v: float) -> str:
    """Compact tick label: 3 significant digits, exponents without '+' or leading zeros."""
    if v == 0:
        return "0"
    s = f"{v:.3g}"
    if "e" in s:
        mant, exp = s.split("e")
        s = f"{mant}e{int(exp)}"
    return s


def log_ticks(lo: float, hi: float) -> tuple[list[float], list[float]]:
    """(labelled ticks, unlabelled minor ticks) for a log axis from lo to hi: the decades,
    and also 2x and 5x of them when fewer than two decades fall inside."""
    lo, hi = min(lo, hi), max(lo, hi)
    e0, e1 = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    inside = lambda v: lo * (1 - 1e-9) <= v <= hi * (1 + 1e-9)  # noqa: E731
    decades = [10.0 ** e for e in range(e0, e1 + 1)]
    major = [v for v in decades if inside(v)]
    minor = [m * v for v in decades for m in range(2, 10) if inside(m * v)]
    if len(major) < 2:
        major = sorted(major + [v for v in minor if round(v / 10 ** math.floor(
            math.log10(v) + 1e-9)) in (2, 5)])
        minor = [v for v in minor if v not in major]
    return major, minor


def auto_range(values, log: bool = True) -> tuple[float, float]:
    """A display range for `values`: the 0.5th and 99.5th percentiles of the finite (and, on
    a log scale, positive) values, widened to whole decades on a log scale."""
    v = np.asarray(values, np.float64).ravel()
    v = v[np.isfinite(v)]
    if log:
        v = v[v > 0]
    if v.size == 0:
        return (1e-6, 1.0) if log else (0.0, 1.0)
    lo, hi = np.percentile(v, [0.5, 99.5])
    if not log:
        return (float(lo), float(hi if hi > lo else lo + 1.0))
    lo = 10.0 ** math.floor(math.log10(lo))
    hi = 10.0 ** math.ceil(math.log10(hi))
    if hi <= lo:
        hi = lo * 10.0
    return float(lo), float(hi)


def normalise(values, lo: float, hi: float, log: bool = True) -> np.ndarray:
    """values -> t in [0, 1] on a linear or log scale from lo to hi (NaN stays NaN; zero or
    negative values on a log scale go to 0)."""
    v = np.asarray(values, np.float64)
    if log:
        if not (lo > 0 and hi > lo):
            raise ValueError(f"a log scale needs 0 < lo < hi (got {lo}, {hi})")
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (np.log10(np.where(v > 0, v, lo)) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
    else:
        if not hi > lo:
            raise ValueError(f"a scale needs lo < hi (got {lo}, {hi})")
        t = (v - lo) / (hi - lo)
    t = np.clip(t, 0.0, 1.0)
    return np.where(np.isnan(v), np.nan, t)


def false_colour(values, lo: float | None = None, hi: float | None = None, log: bool = True,
                 title: str | None = None, scale: int | None = None) -> np.ndarray:
    """A (H, W) array as a viridis image with a vertical colour bar on its right, the bar's
    numbers drawn beside it, and an optional title above: uint8 (H', W', 3).

    lo/hi default to `auto_range(values, log)`; values outside are clipped, NaN is grey.
    Small images are enlarged by an integer `scale` (default: to about 200 pixels high) so
    that the bar's numbers fit."""
    v = np.asarray(values, np.float64)
    if v.ndim != 2:
        raise ValueError("false_colour takes a (H, W) array")
    if lo is None or hi is None:
        alo, ahi = auto_range(v, log)
        lo = alo if lo is None else lo
        hi = ahi if hi is None else hi
    h, w = v.shape
    if scale is None:
        scale = max(1, min(16, math.ceil(200 / max(h, 1))))
    img = raster.upscale(viridis(normalise(v, lo, hi, log)), scale)
    ih, iw = img.shape[:2]

    if log:
        major, minor = log_ticks(lo, hi)
    else:
        major = list(np.linspace(lo, hi, 5))
        minor = []
    labels = [format_number(t) for t in major]
    label_w = max(raster.text_size(s)[0] for s in labels) if labels else 0
    pad, bar_w, tick = 8, 14, 4
    title_h = raster.text_size(title)[1] + 6 if title else 0
    th = raster.GLYPH_H
    top = pad + title_h
    height = top + max(ih, 60) + pad + th // 2
    width = pad + iw + pad + bar_w + tick + 3 + label_w + pad
    if title:
        width = max(width, pad + raster.text_size(title)[0] + pad)
    out = raster.canvas(height, width)
    out[top:top + ih, pad:pad + iw] = img
    if title:
        raster.draw_text(out, pad, pad, title, INK)

    # The bar: t = 1 at the top, 0 at the bottom, as tall as the image.
    bx = pad + iw + pad
    bh = max(ih, 60)
    t = 1.0 - (np.arange(bh) + 0.5) / bh
    out[top:top + bh, bx:bx + bar_w] = viridis(t)[:, None, :]
    out[top:top + bh, bx - 1] = INK
    out[top:top + bh, bx + bar_w] = INK
    out[top - 1, bx - 1:bx + bar_w + 1] = INK
    out[top + bh, bx - 1:bx + bar_w + 1] = INK

    def ypos(val):
        tt = float(normalise(np.array([val]), lo, hi, log)[0])
        return top + (1.0 - tt) * (bh - 1)

    for val in minor:
        y = int(round(ypos(val)))
        out[y, bx + bar_w:bx + bar_w + tick // 2 + 1] = INK
    for val, s in zip(major, labels):
        y = int(round(ypos(val)))
        out[y, bx + bar_w:bx + bar_w + tick + 1] = INK
        raster.draw_text(out, bx + bar_w + tick + 3, y - 3, s, INK, anchor="lt")
    return raster.to_uint8(out)


def _axis_map(lo, hi, a, b):
    la, lb = math.log10(lo), math.log10(hi)
    return lambda v: a + (math.log10(v) - la) / (lb - la) * (b - a)


def _log_extent(values, pad: float = 0.06) -> tuple[float, float]:
    v = np.asarray([x for x in values if x > 0 and math.isfinite(x)], np.float64)
    if v.size == 0:
        return 0.1, 10.0
    a, b = math.log10(v.min()), math.log10(v.max())
    if b - a < 0.3:  # a flat curve: show at least half a decade
        mid = (a + b) / 2
        a, b = mid - 0.3, mid + 0.3
    d = (b - a) * pad
    return 10.0 ** (a - d), 10.0 ** (b + d)


def loglog_plot(curves, xlabel: str, ylabel: str, title: str | None = None,
                hline: tuple[float, str] | None = None, size=(900, 600)) -> np.ndarray:
    """A log-log line plot: `curves` is a list of (label, xs, ys); points with x or y not
    positive and finite are left out. `hline` = (y, label) draws a dashed horizontal line
    (a target). One colour and marker per curve, a legend, decade grid lines and tick
    numbers. Returns uint8 (H, W, 3)."""
    W, H = size
    img = raster.canvas(H, W)
    left, right, top, bottom = 100, W - 24, 48 if title else 24, H - 70
    xs_all = [x for _, xs, ys in curves for x, y in zip(xs, ys) if x > 0 and y > 0]
    ys_all = [y for _, xs, ys in curves for x, y in zip(xs, ys) if x > 0 and y > 0]
    if hline is not None and hline[0] > 0:
        ys_all.append(hline[0])
    xlo, xhi = _log_extent(xs_all)
    ylo, yhi = _log_extent(ys_all)
    fx = _axis_map(xlo, xhi, left, right)
    fy = _axis_map(ylo, yhi, bottom, top)

    # Grid, ticks and numbers.
    xmaj, xmin = log_ticks(xlo, xhi)
    ymaj, ymin = log_ticks(ylo, yhi)
    for v in xmaj:
        x = int(round(fx(v)))
        img[top:bottom, x] = GRID
    for v in ymaj:
        y = int(round(fy(v)))
        img[y, left:right] = GRID
    img[top:bottom + 1, left] = INK
    img[bottom, left:right + 1] = INK
    img[top, left:right + 1] = INK
    img[top:bottom + 1, right] = INK
    for v in xmin:
        x = int(round(fx(v)))
        img[bottom - 4:bottom, x] = INK
    for v in ymin:
        y = int(round(fy(v)))
        img[y, left + 1:left + 5] = INK
    for v in xmaj:
        x = int(round(fx(v)))
        img[bottom - 8:bottom, x] = INK
        raster.draw_text(img, x, bottom + 8, format_number(v), INK, scale=2, anchor="ct")
    for v in ymaj:
        y = int(round(fy(v)))
        img[y, left + 1:left + 9] = INK
        raster.draw_text(img, left - 8, y, format_number(v), INK, scale=2, anchor="rm")
    raster.draw_text(img, (left + right) // 2, H - 8, xlabel, INK, scale=2, anchor="cb")
    raster.draw_text(img, 8, (top + bottom) // 2, ylabel, INK, scale=2, anchor="lm", rotate=True)
    if title:
        raster.draw_text(img, (left + right) // 2, 12, title, INK, scale=2, anchor="ct")

    if hline is not None and ylo <= hline[0] <= yhi:
        y = fy(hline[0])
        raster.draw_line(img, left + 1, y, right - 1, y, (0.35, 0.35, 0.35), 1.5, dash=8)
        raster.draw_text(img, left + 12, int(y) - 4, hline[1], (0.35, 0.35, 0.35), scale=2,
                         anchor="lb")

    # Curves, clipped to the plot area by drawing into a view of it.
    area = img[top + 1:bottom, left + 1:right]
    drawn = []
    for i, (label, xs, ys) in enumerate(curves):
        colour = PALETTE[i % len(PALETTE)]
        marker = raster.MARKERS[i % len(raster.MARKERS)]
        pts = sorted((x, y) for x, y in zip(xs, ys) if x > 0 and y > 0
                     and math.isfinite(x) and math.isfinite(y))
        px = [fx(x) - left - 1 for x, _ in pts]
        py = [fy(y) - top - 1 for _, y in pts]
        raster.draw_polyline(area, px, py, colour, 2.0)
        for x, y in zip(px, py):
            raster.draw_marker(area, x, y, marker, colour, 5.0)
        for j in range(len(px)):  # points along the curve, to keep the legend off it
            nxt = (px[j + 1], py[j + 1]) if j + 1 < len(px) else (px[j], py[j])
            for t in np.linspace(0.0, 1.0, 40):
                drawn.append((left + 1 + px[j] + t * (nxt[0] - px[j]),
                              top + 1 + py[j] + t * (nxt[1] - py[j])))

    # Legend: in the corner of the plot that covers the fewest curve points.
    if curves:
        lw = max(raster.text_size(lbl, 2)[0] for lbl, _, _ in curves)
        row = 26
        bw, bh = 16 + 36 + 10 + lw + 12, 10 + row * len(curves)
        corners = [(right - bw - 10, top + 10), (left + 10, bottom - bh - 10),
                   (right - bw - 10, bottom - bh - 10), (left + 10, top + 10)]
        d = np.array(drawn) if drawn else np.zeros((0, 2))

        def covered(c):
            x0, y0 = c
            return int(((d[:, 0] >= x0 - 6) & (d[:, 0] <= x0 + bw + 6) &
                        (d[:, 1] >= y0 - 6) & (d[:, 1] <= y0 + bh + 6)).sum())
        x0, y0 = min(corners, key=covered)
        raster.fill_rect(img, x0, y0, x0 + bw, y0 + bh, (1.0, 1.0, 1.0))
        img[y0, x0:x0 + bw] = (0.6, 0.6, 0.6)
        img[y0 + bh, x0:x0 + bw] = (0.6, 0.6, 0.6)
        img[y0:y0 + bh, x0] = (0.6, 0.6, 0.6)
        img[y0:y0 + bh + 1, x0 + bw] = (0.6, 0.6, 0.6)
        for i, (label, _, _) in enumerate(curves):
            colour = PALETTE[i % len(PALETTE)]
            y = y0 + 5 + row * i + row // 2
            raster.draw_line(img, x0 + 12, y, x0 + 48, y, colour, 2.0)
            raster.draw_marker(img, x0 + 30, y, raster.MARKERS[i % len(raster.MARKERS)], colour, 5.0)
            raster.draw_text(img, x0 + 60, y, label, INK, scale=2, anchor="lm")
    return raster.to_uint8(img)


def montage(panels, background=(0.12, 0.12, 0.12), ink=(0.95, 0.95, 0.95),
            gap: int = 8) -> np.ndarray:
    """Images side by side, each with label lines above it: `panels` is a list of
    (uint8 (h, w, 3) image, list of label strings). Returns uint8 RGB."""
    if not panels:
        raise ValueError("montage needs at least one panel")
    ph = max(p.shape[0] for p, _ in panels)
    pw = max(p.shape[1] for p, _ in panels)
    nlines = max(len(lbl) for _, lbl in panels)
    longest = max((len(s) for _, lbl in panels for s in lbl), default=1)
    tscale = 2 if longest * raster.ADVANCE_X * 2 <= pw else 1
    pw = max(pw, longest * raster.ADVANCE_X * tscale)  # labels never run into the next panel
    line_h = raster.ADVANCE_Y * tscale
    label_h = nlines * line_h + 6
    H = gap + label_h + ph + gap
    W = gap + len(panels) * (pw + gap)
    img = raster.canvas(H, W, background)
    for i, (p, labels) in enumerate(panels):
        x = gap + i * (pw + gap)
        for j, s in enumerate(labels):
            raster.draw_text(img, x, gap + j * line_h, s, ink, scale=tscale)
        y = gap + label_h
        img[y:y + p.shape[0], x:x + p.shape[1]] = np.asarray(p, np.float64) / 255.0
    return raster.to_uint8(img)
