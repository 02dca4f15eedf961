"""The analysis figures, drawn with matplotlib (imported only here, inside the functions, so
that the command line starts without it): error against time on log-log axes with the
runs' intervals as bands and the target as a line; false-colour maps sharing one scale
and one colour bar; image crops side by side. `save` writes a figure as PNG (for the
reports) and PDF (vector, for papers). Figures are made with matplotlib.figure.Figure, not
pyplot: no global state, no display needed."""

from __future__ import annotations

import math

import numpy as np

FORMATS = ("png", "pdf")
DPI = 120
GREY = (0.5, 0.5, 0.5)


def format_number(v: float) -> str:
    """Compact label: 3 significant digits, exponents without '+' or leading zeros."""
    if v == 0:
        return "0"
    s = f"{v:.3g}"
    if "e" in s:
        mant, exp = s.split("e")
        s = f"{mant}e{int(exp)}"
    return s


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


def _figure(width: float, height: float):
    # Laid out by hand (inches below): matplotlib's constrained layout took about half a
    # second a figure here, and the maps and crops are plain grids.
    from matplotlib.figure import Figure
    return Figure(figsize=(width, height), dpi=DPI)


def _grid(fig, rows: int, cols: int, pw: float, ph: float, left: float, top: float,
          hgap: float, vgap: float):
    """rows x cols axes of pw x ph inches, the first `left` inches from the left edge and
    `top` from the top, hgap/vgap inches apart."""
    W, H = fig.get_size_inches()
    axes = []
    for r in range(rows):
        for c in range(cols):
            x = left + c * (pw + hgap)
            y = H - top - ph - r * (ph + vgap)
            axes.append(fig.add_axes((x / W, y / H, pw / W, ph / H)))
    return axes


def _plain_log_labels(axis) -> None:
    """Tick labels of a log axis as plain numbers ('0.01', '2e-3'), the minor ticks' only at
    2x and 5x and only where the axis spans less than two decades: matplotlib's default
    typesets each label as mathtext, which took most of a figure's drawing time."""
    from matplotlib.ticker import FuncFormatter

    def minor(v, _pos):
        lo, hi = sorted(axis.get_view_interval())
        if not (lo > 0 and math.log10(hi / lo) < 2.0) or v <= 0:
            return ""
        mant = v / 10.0 ** math.floor(math.log10(v) + 1e-9)
        return format_number(v) if round(mant) in (2, 5) and abs(mant - round(mant)) < 1e-6 else ""
    axis.set_major_formatter(FuncFormatter(lambda v, _pos: format_number(v) if v > 0 else ""))
    axis.set_minor_formatter(FuncFormatter(minor))


def error_vs_time(points: list[dict], time_key: str, target: float | None = None,
                  title: str = "", slopes: dict | None = None, xlabel: str | None = None):
    """relMSE against seconds per render, log-log: per variant its points (mean over runs,
    at the mean time), joined, with the 95 % interval as a band; the target as a dashed
    line. time_key: 'wall_seconds' or 'kernel_seconds'. slopes: {label: slope} shown in the
    legend. A band's lower edge cut at 0 is drawn to the foot of the axes."""
    fig = _figure(7.5, 5.0)
    ax = fig.add_axes((0.12, 0.11, 0.85, 0.81 if title else 0.85))
    labels = list(dict.fromkeys(p["estimator"] for p in points))
    ys = [v for p in points for v in (p["relmse"], p["relmse_lo"], p["relmse_hi"])
          if v is not None and v > 0]
    if target:
        ys.append(target)
    floor = min(ys) / 2.0 if ys else 1e-6
    for i, label in enumerate(labels):
        # In budget order: a point that took less time than a smaller budget shows as a
        # line running backwards, not hidden by sorting.
        ps = sorted((p for p in points if p["estimator"] == label), key=lambda p: p["budget"])
        t = np.array([p[time_key] for p in ps])
        m = np.array([p["relmse"] for p in ps])
        colour = f"C{i % 10}"
        name = label if not slopes or slopes.get(label) is None else (
            f"{label} (slope {slopes[label]:.2f})")
        ax.plot(t, m, marker="os^Dvp<>h*"[i % 10], color=colour, label=name, lw=1.6, ms=5)
        if all(p["relmse_lo"] is not None for p in ps):
            lo = np.array([p["relmse_lo"] if p["relmse_lo"] > 0 else floor for p in ps])
            hi = np.array([p["relmse_hi"] for p in ps])
            ax.fill_between(t, lo, hi, color=colour, alpha=0.2, lw=0)
    if target:
        ax.axhline(target, color="0.35", ls="--", lw=1.2, label=f"target {format_number(target)}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):
        _plain_log_labels(axis)
    ax.set_ylim(bottom=floor)
    ax.grid(True, which="major", color="0.88")
    ax.grid(True, which="minor", color="0.95", lw=0.5)
    ax.set_xlabel(xlabel or {"wall_seconds": "wall seconds per render (warm: compile and "
                                              "set-up excluded)",
                             "kernel_seconds": "kernel seconds per render (device time)"
                             }.get(time_key, time_key))
    runs = max((p["runs"] for p in points), default=1)
    ax.set_ylabel("relMSE, mean of %d run%s" % (runs, "s" if runs > 1 else "")
                  + (" and 95 % interval" if runs > 1 else ""))
    if title:
        ax.set_title(title)
    ax.legend(loc="best", fontsize="small")
    return fig


def maps(panels: list[tuple[str, np.ndarray]], lo: float, hi: float, log: bool = True,
         title: str = "", colourbar_label: str = "", cmap: str = "viridis", columns: int = 4):
    """False-colour (H, W) maps side by side on one scale [lo, hi] and one colour bar.
    Values past the scale take its end colours (the bar's arrows say so), zeros on a log
    scale the bottom one; NaN is grey."""
    from matplotlib import colormaps
    from matplotlib.colors import LogNorm, Normalize
    n = len(panels)
    if n == 0:
        raise ValueError("maps needs at least one panel")
    cols = min(n, columns)
    rows = math.ceil(n / cols)
    h, w = panels[0][1].shape[:2]
    pw = 2.8
    ph = pw * h / max(w, 1)
    head, cap, gap, bar = (0.45 if title else 0.1), 0.3, 0.15, 1.2
    fig = _figure(0.15 + cols * (pw + gap) + bar, head + rows * (ph + cap) + 0.15)
    cm = colormaps[cmap].with_extremes(bad=GREY)
    norm = LogNorm(lo, hi) if log else Normalize(lo, hi)
    axes = _grid(fig, rows, cols, pw, ph, 0.15, head + cap, gap, cap)
    im = None
    for ax, (label, values) in zip(axes, panels):
        v = np.asarray(values, np.float64)
        shown = np.where(np.isnan(v), np.nan, np.clip(v, lo, hi))
        im = ax.imshow(shown, cmap=cm, norm=norm, interpolation="nearest")
        ax.set_title(label, fontsize="small")
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axes[n:]:
        ax.set_axis_off()
    W, H = fig.get_size_inches()
    x0 = 0.15 + cols * (pw + gap) + 0.05
    y0 = H - head - cap - (rows * (ph + cap) - cap)
    cax = fig.add_axes((x0 / W, y0 / H, 0.15 / W, (rows * (ph + cap) - cap) / H))
    below, above = _extends(panels, lo, hi)
    cb = fig.colorbar(im, cax=cax, extend={(0, 0): "neither", (1, 0): "min", (0, 1): "max",
                                           (1, 1): "both"}[(below, above)])
    cb.set_label(colourbar_label)
    if log:
        _plain_log_labels(cb.ax.yaxis)
    if title:
        fig.suptitle(title, y=1.0 - 0.08 / H, va="top")
    return fig


def _extends(panels, lo, hi) -> tuple[int, int]:
    below = any(np.nanmin(np.asarray(v, np.float64)) < lo for _, v in panels)
    above = any(np.nanmax(np.asarray(v, np.float64)) > hi for _, v in panels)
    return int(below), int(above)


def crops(panels: list[tuple[str, np.ndarray]], title: str = ""):
    """Images (uint8 (h, w, 3) display values) side by side, each under its caption
    (lines joined with newlines), pixels shown as squares."""
    n = len(panels)
    if n == 0:
        raise ValueError("crops needs at least one panel")
    h, w = panels[0][1].shape[:2]
    pw = 2.6
    ph = pw * h / max(w, 1)
    lines = max(caption.count("\n") + 1 for caption, _ in panels)
    head, cap, gap = (0.4 if title else 0.05), 0.17 * lines + 0.1, 0.12
    fig = _figure(0.1 + n * (pw + gap), head + cap + ph + 0.1)
    axes = _grid(fig, 1, n, pw, ph, 0.1, head + cap, gap, 0.0)
    for ax, (caption, img) in zip(axes, panels):
        ax.imshow(np.asarray(img, np.uint8), interpolation="nearest")
        ax.set_title(caption, fontsize="small")
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        H = fig.get_size_inches()[1]
        fig.suptitle(title, y=1.0 - 0.08 / H, va="top")
    return fig


def save(fig, stem, formats=FORMATS, metadata: dict | None = None) -> list[str]:
    """Write `fig` as stem.png, stem.pdf, ... (each atomically); the names written."""
    from pathlib import Path

    from manylights.renderer.output import atomic_path
    stem = Path(stem)
    names = []
    for fmt in formats:
        path = stem.with_name(f"{stem.name}.{fmt}")
        md = None
        if metadata and fmt == "png":
            md = {str(k): str(v) for k, v in metadata.items()}
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, metadata=md)
        names.append(path.name)
    return names
