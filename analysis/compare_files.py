"""The files of `manylights compare`, from a Comparison and its tables: results.json (the
record: every render, the means per budget, the ranking, the set-up, the machine),
results.csv (per render), points.csv (per budget, with intervals), the figures as PNG and
PDF, report.md and report.html. Every file is written atomically."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import html_report, metrics, plots, report
from .metrics import EPS

ORDER_TEXT = ("programs built and warmed for every estimator first; then run by run, "
              "estimator by estimator, budget by budget")


def _jsonable_seeds(comparison) -> dict:
    out = {}
    for (label, b, run), s in comparison.seeds.items():
        out.setdefault(label, {}).setdefault(str(b), []).append(s)
    return out


def _map_panels(comparison, picks, reference, kind: str, exposure: float):
    from .flip import flip_map
    panels = []
    for label, p in picks.items():
        mean, var = comparison.images[(label, p["budget"])]
        if kind == "variance":
            across = comparison.across_runs_variance(label, p["budget"])
            v = ((across if across is not None else var)
                 / (reference.image ** 2 + EPS)).mean(axis=-1)
        elif kind == "error":
            v = metrics.relmse_map(mean, reference.image)
        else:
            v = flip_map(mean, reference.image, exposure)[0]
        panels.append((label, v))
    return panels


def _shared_log_range(panels) -> tuple[float, float]:
    return plots.auto_range(np.concatenate([np.ravel(v) for _, v in panels]))


def write_figures(out: Path, comparison, tabs: dict, reference, *, scene_name: str,
                  target: float, exposure: float, crop) -> tuple[list[str], dict, tuple]:
    """Every figure; (file names written, the maps' scales, the crop window)."""
    from manylights.renderer.output import to_srgb8

    from .summary import crop_window
    files, scales = [], {}
    pts, summ = tabs["points"], tabs["summary"]
    for key, stem, word in (("wall_seconds", "error_vs_time", "wall"),
                            ("kernel_seconds", "error_vs_kernel_time", "kernel")):
        slope_key = "slope" if word == "wall" else "kernel_slope"
        fig = plots.error_vs_time(pts, key, target, f"relMSE against {word} time: {scene_name}",
                                  {s["estimator"]: s[slope_key] for s in summ})
        files += plots.save(fig, out / stem)

    et = tabs["equal_time"]
    picks = et["picks"]
    chosen = [comparison.images[(label, p["budget"])][0] for label, p in picks.items()]
    h, w = reference.image.shape[:2]
    if crop is None:
        size = min(w, h, max(16, min(w, h) // 3))
        crop = crop_window(chosen, reference.image, size)
    x, y, cw, ch = crop
    panels = []
    for (label, p), im in zip(picks.items(), chosen):
        run0 = _run0(comparison, label, p["budget"])
        panels.append((f"{label}\n{run0['spp']} spp, {run0['wall_seconds']:.3g} s\n"
                       f"relMSE {run0['relmse']:.3g}",
                       to_srgb8(im[y:y + ch, x:x + cw], exposure)))
    ref_label = (f"all, {reference.spp} spp" if reference.source == "rendered"
                 else Path(reference.path).name)
    est = reference.estimated_relmse
    panels.append((f"reference\n{ref_label}\nest. relMSE "
                   + (f"{est:.3g}" if est is not None else "?"),
                   to_srgb8(reference.image[y:y + ch, x:x + cw], exposure)))
    fig = plots.crops(panels, f"At equal time (about {plots.format_number(et['time'])} s "
                              f"wall), x={x}, y={y}, {cw}x{ch} pixels")
    files += plots.save(fig, out / "crops")

    runs = (f"across {comparison.runs} runs" if comparison.runs > 1
            else "from each render's own samples")
    for kind, stem, label, log, title in (
            ("variance", "variance_maps", "variance of the mean / (ref^2 + 0.01)", True,
             f"Relative variance at equal time ({runs})"),
            ("error", "error_maps", "(x - ref)^2 / (ref^2 + 0.01)", True,
             "Relative squared error at equal time (run 0)"),
            ("flip", "flip_maps", "FLIP", False, "FLIP at equal time (run 0)")):
        mp = _map_panels(comparison, picks, reference, kind, exposure)
        lo, hi = _shared_log_range(mp) if log else (0.0, 1.0)
        scales[stem] = {"lo": lo, "hi": hi, "log": log, "shows": "mean of R, G, B"
                        if kind != "flip" else "FLIP map"}
        mp = [(f"{lbl} ({plots.format_number(float(picks[lbl]['budget']))}"
               f"{' s' if comparison.budget_kind == 'seconds' else ' spp'})", v)
              for lbl, v in mp]
        fig = plots.maps(mp, lo, hi, log, title, label,
                         cmap="magma" if kind == "flip" else "viridis")
        files += plots.save(fig, out / stem)
    return files, scales, (x, y, cw, ch)


def _run0(comparison, label, budget) -> dict:
    return next(r for r in comparison.rows
                if r["estimator"] == label and r["budget"] == budget and r["run"] == 0)


def make_record(comparison, tabs: dict, reference, *, scene_path: str, scene, options,
                target: float, seed: int, warnings: list[str]) -> dict:
    """results.json's record (files, crops and map scales are added by write_comparison)."""
    from manylights.version import __version__
    d = options.as_dict()
    d.pop("estimator", None)
    picks = {}
    for label, p in tabs["equal_time"]["picks"].items():
        r0 = _run0(comparison, label, p["budget"])
        picks[label] = {**p, "shown_relmse": r0["relmse"], "shown_flip": r0["flip"],
                        "shown_seed": r0["seed"]}
    n = len(comparison.seeds)
    return {
        "scene": str(scene_path), "width": scene.sensor.width, "height": scene.sensor.height,
        "num_lights": len(scene.lights), "device": comparison.device,
        "machine": report.machine(), "options": options.as_dict(),
        "options_text": ", ".join(f"{k}={'scene' if v is None else v}" for k, v in d.items()),
        "variants": [{"label": v.label, "options": v.options.as_dict()}
                     for v in comparison.variants],
        "budget_kind": comparison.budget_kind, "budgets": comparison.budgets,
        "runs": comparison.runs, "target": target, "seed": seed,
        "seeds": _jsonable_seeds(comparison),
        "seeds_text": (f"renders {seed}..{seed + n - 1} (by estimator, then budget, then run)"
                       + (f", reference {reference.seed}" if reference.source == "rendered"
                          else "")),
        "order_text": ORDER_TEXT,
        "scene_setup_seconds": comparison.scene_setup_seconds, "setup": comparison.setup,
        "reference": reference.as_dict(), "rows": comparison.rows,
        "points": tabs["points"], "summary": tabs["summary"],
        "equal_time": {"time": tabs["equal_time"]["time"], "picks": picks},
        "warnings": warnings, "metrics": report.METRIC_TEXT, "eps": EPS,
        "version": __version__,
    }


def warnings_for(comparison, reference, width: int, height: int) -> list[str]:
    """The warnings a reader of the numbers needs: a noisy reference, a few pixels deciding
    relMSE, non-finite samples."""
    from .compare import TOP_FRACTION
    rows = comparison.rows
    out = []
    min_relmse = min(r["relmse"] for r in rows)
    if reference.estimated_relmse is not None and reference.estimated_relmse > min_relmse / 10:
        out.append(f"the reference is too noisy: its estimated relMSE "
                   f"{reference.estimated_relmse:.3g} exceeds 1/10 of the smallest relMSE "
                   f"measured ({min_relmse:.3g}); render it with more samples")
    spiky = [r for r in rows if r["relmse_top_share"] >= 0.5]
    if spiky:
        k = max(1, math.ceil(TOP_FRACTION * width * height))
        out.append(f"in {len(spiky)} of {len(rows)} renders half or more of the relMSE "
                   f"comes from the worst 0.1 % of pixels ({k}): rare bright paths (such "
                   f"as camera rays grazing small emitters), or pixels where the reference "
                   f"missed them, decide those numbers; expect wide intervals")
    bad = sum(r["nonfinite_samples"] for r in rows)
    if bad:
        out.append(f"{bad} non-finite samples were left out of the renders (a bug)")
    return out


def write_comparison(out, comparison, tabs: dict, reference, record: dict, *,
                     scene_name: str, exposure: float = 0.0, crop=None) -> dict:
    """Write every file into the folder `out`; returns the record with its file list."""
    from manylights.renderer.output import write_json

    from .images import write_csv, write_text
    out = Path(out)
    files, scales, (x, y, cw, ch) = write_figures(
        out, comparison, tabs, reference, scene_name=scene_name, target=record["target"],
        exposure=exposure, crop=crop)
    record["crops"] = {"x": x, "y": y, "w": cw, "h": ch, "time": tabs["equal_time"]["time"]}
    record["map_scales"] = scales
    record["files"] = files + ["points.csv", "results.csv", "results.json", "report.md",
                               "report.html"]
    write_csv(out / "results.csv", comparison.rows, report.CSV_COLUMNS)
    write_csv(out / "points.csv", tabs["points"], report.POINT_COLUMNS)
    write_text(out / "report.md", report.report_markdown(record))
    write_text(out / "report.html", html_report.report_html(record, out))
    write_json(out / "results.json", record)
    return record
