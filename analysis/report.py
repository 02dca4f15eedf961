"""The comparison's report as text: the tables (header and rows of strings, shared by
report.md and report.html), report.md itself and the definitions. Input is results.json's
record; writing files is analysis.compare_files'."""

from __future__ import annotations

import os
import platform

from .plots import format_number

CSV_COLUMNS = ("estimator", "budget", "run", "spp", "seed", "relmse", "mse", "mare", "flip",
               "kernel_seconds", "wall_seconds", "efficiency")
POINT_COLUMNS = ("estimator", "budget", "runs", "spp", "relmse", "relmse_lo", "relmse_hi",
                 "flip", "flip_lo", "flip_hi", "mse", "mare", "wall_seconds",
                 "wall_seconds_sd", "kernel_seconds", "kernel_seconds_sd", "efficiency")

METRIC_TEXT = """\
- relMSE = mean over pixels and channels of (x - ref)^2 / (ref^2 + 0.01);
- MSE = mean over pixels and channels of (x - ref)^2;
- MARE (mean absolute relative error) = mean over pixels and channels of
  |x - ref| / (|ref| + 0.01);
- FLIP: the mean of the FLIP map (flip-evaluator, LDR, 67 pixels per degree) between the
  render and the reference, both tone-mapped as the PNG previews are (2^exposure, clipped to
  [0, 1], sRGB); 0 is identical, 1 the largest difference;
- seconds: per render, warm: every program is built, and a 1-spp render run through the same
  pass loop, before anything is timed; that set-up is its own column. Wall seconds are the
  render call's, kernel seconds the device's (OpenCL profiling);
- intervals: 95 % Student-t intervals of the mean over the R runs (independent seeds) of a
  budget, mean +- t(0.975, R-1) sd / sqrt(R); a relMSE's is cut at 0;
- efficiency = 1 / (mean relMSE x mean wall seconds) (larger is better);
- time to target: the wall (or kernel) seconds at which the mean relMSE first reaches the
  target, by linear interpolation of log relMSE against log seconds between the two budgets
  around it; never extrapolated: "not reached" past the largest budget, and "<= t" when the
  smallest budget already reaches it (t is then only an upper bound). Its interval is where
  the band's lower and upper edges reach the target (earliest and latest time);
- slope: least squares of log relMSE against log wall (or kernel) seconds over the budgets,
  for each run apart, then the mean of the R slopes and its t interval; an unbiased
  estimator whose time grows in proportion to its samples has slope -1;
- a measured relMSE includes the reference's own error (for independent images, about the
  reference's estimated relMSE is added), hence the warning when that exceeds 1/10 of the
  smallest relMSE measured. The estimate, mean(var / (ref^2 + 0.01)) from the reference's
  variance channels, misses rare events its samples did not see."""


def machine() -> dict:
    cpu = None
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")),
                       None)
    except OSError:
        pass
    return {"node": platform.node(), "cpu_count": os.cpu_count(),
            "platform": platform.platform(), "processor": platform.processor() or None,
            "cpu_model": cpu, "python": platform.python_version()}


def fmt(v, unit: str = "") -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return format_number(v) + unit
    return f"{v}{unit}"


def interval(mean, lo, hi, unit: str = "") -> str:
    """'m [lo, hi]', or 'm' without an interval."""
    if mean is None:
        return "—"
    if lo is None or hi is None:
        return fmt(mean, unit)
    return f"{fmt(mean, unit)} [{fmt(lo)}, {fmt(hi)}]"


def _time(t, how) -> str:
    if t is None:
        return "not reached"
    return ("<= " if how == "first-point" else "") + format_number(t) + " s"


def time_to_target(s: dict, key: str = "time_to_target") -> str:
    """'t [lo, hi]'; 'n.r.' (not reached) inside the brackets."""
    mid = _time(s[key], s[key + "_how"])
    if s.get(key + "_lo_how") is None or (s[key] is None and s[key + "_lo"] is None):
        return mid

    def bound(which):
        t = s[key + which]
        return "n.r." if t is None else _time(t, s[key + which + "_how"])[:-2]
    return f"{mid} [{bound('_lo')}, {bound('_hi')}]"


def ranked_table(record: dict) -> tuple[list[str], list[list[str]]]:
    head = ["rank", "estimator", "time to target (wall) [95 %]", "time to target (kernel)",
            "slope (wall)", "slope (kernel)", "relMSE at largest budget", "FLIP there",
            "efficiency there", "spp/s", "set-up s (compile)", "warm-up s"]
    rows = []
    for s in record["summary"]:
        rows.append([str(s["rank"]), s["estimator"], time_to_target(s),
                     time_to_target(s, "kernel_time_to_target"),
                     interval(s["slope"], s["slope_lo"], s["slope_hi"]),
                     interval(s["kernel_slope"], s["kernel_slope_lo"], s["kernel_slope_hi"]),
                     interval(s["final_relmse"], s["final_relmse_lo"], s["final_relmse_hi"]),
                     interval(s["final_flip"], s["final_flip_lo"], s["final_flip_hi"]),
                     fmt(s["final_efficiency"]), fmt(s["spp_per_second"]),
                     f"{fmt(s['setup_seconds'])} ({fmt(s['compile_seconds'])})",
                     fmt(s["warmup_seconds"])])
    return head, rows


def points_table(record: dict) -> tuple[list[str], list[list[str]]]:
    unit = "s" if record["budget_kind"] == "seconds" else " spp"
    head = ["estimator", "budget", "runs", "spp", "relMSE [95 %]", "FLIP [95 %]", "MSE",
            "MARE", "wall s (sd)", "kernel s (sd)", "efficiency"]
    rows = []
    for p in record["points"]:
        spp = (fmt(p["spp"]) if p["spp_min"] == p["spp_max"]
               else f"{p['spp_min']}..{p['spp_max']}")
        rows.append([p["estimator"], fmt(float(p["budget"])) + unit, str(p["runs"]), spp,
                     interval(p["relmse"], p["relmse_lo"], p["relmse_hi"]),
                     interval(p["flip"], p["flip_lo"], p["flip_hi"]), fmt(p["mse"]),
                     fmt(p["mare"]), f"{fmt(p['wall_seconds'])} ({fmt(p['wall_seconds_sd'])})",
                     f"{fmt(p['kernel_seconds'])} ({fmt(p['kernel_seconds_sd'])})",
                     fmt(p["efficiency"])])
    return head, rows


def equal_time_table(record: dict) -> tuple[list[str], list[list[str]]]:
    et = record["equal_time"]
    head = ["estimator", "budget", "mean wall s", "relMSE [95 %]", "FLIP [95 %]",
            "shown: run 0's relMSE", "its FLIP"]
    rows = []
    for label, e in et["picks"].items():
        rows.append([label, fmt(float(e["budget"])), fmt(e["wall_seconds"]),
                     interval(e["relmse"], e["relmse_lo"], e["relmse_hi"]),
                     interval(e["flip"], e["flip_lo"], e["flip_hi"]),
                     fmt(e["shown_relmse"]), fmt(e["shown_flip"])])
    return head, rows


def about(record: dict) -> list[tuple[str, str]]:
    """(name, text) pairs describing the run: machine, device, scene, options, ..."""
    m = record["machine"]
    ref = record["reference"]
    kind = record["budget_kind"]
    return [
        ("machine", f"{m['node']} ({m.get('cpu_model') or m.get('processor') or '?'}, "
                    f"{m['cpu_count']} CPUs, {m['platform']})"),
        ("device", record["device"]),
        ("scene", f"{record['scene']} ({record['width']}x{record['height']}, "
                  f"{record['num_lights']} lights)"),
        ("options", record["options_text"]),
        ("budgets", f"{', '.join(format_number(float(b)) for b in record['budgets'])} "
                    f"({'wall seconds' if kind == 'seconds' else 'samples per pixel'}), "
                    f"{record['runs']} run(s) each"),
        ("seeds", record["seeds_text"]),
        ("order", record["order_text"]),
        ("set-up", f"scene (BVH, upload) {fmt(record['scene_setup_seconds'])} s, once; each "
                   f"estimator's in the ranked table, never inside a point"),
        ("reference", f"{ref['description']}; its estimated relMSE: "
                      f"{fmt(ref['estimated_relmse'])}"),
        ("target relMSE", format_number(record["target"])),
        ("version", str(record.get("version", "?"))),
    ]


def _md_table(head, rows, text_columns=(1,)) -> list[str]:
    out = ["| " + " | ".join(head) + " |",
           "|" + "|".join("---" if i in text_columns else "---:" for i in range(len(head)))
           + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def report_markdown(record: dict) -> str:
    """report.md from results.json's record."""
    lines = [f"# Error against run time: {record['scene']}", ""]
    lines += [f"- {k}: {v}" for k, v in about(record)] + [""]
    for w in record.get("warnings", []):
        lines += [f"> warning: {w}", ""]
    lines += ["## Ranked by time to target", ""] + _md_table(*ranked_table(record))
    lines += ["", "## Mean over runs, per budget", ""]
    lines += _md_table(*points_table(record), text_columns=(0,))
    et = record["equal_time"]
    lines += ["", f"## At equal time (closest to {format_number(et['time'])} s wall)", ""]
    lines += _md_table(*equal_time_table(record), text_columns=(0,))
    lines += ["", "Every render (each run, seed and time) is in results.csv and results.json.",
              "", "## Definitions", "", METRIC_TEXT, ""]
    figs = [f for f in record.get("files", []) if f.endswith(".png")]
    if figs:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figs]
        c = record.get("crops")
        if c:
            lines += ["", f"Crops: x={c['x']}, y={c['y']}, {c['w']}x{c['h']} pixels of each "
                          f"estimator's run-0 render at the budget closest to "
                          f"{format_number(et['time'])} s."]
        lines.append("")
    return "\n".join(lines)


def ranked_table_markdown(record: dict) -> str:
    """Just the ranked table (printed by the command, and for the README)."""
    return "\n".join(_md_table(*ranked_table(record)))
