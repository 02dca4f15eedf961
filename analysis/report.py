"""The comparison's report: results.json's record and report.md's text (strings and dicts;
writing them is the command's)."""

from __future__ import annotations

import os
import platform

from .plots import format_number

CSV_COLUMNS = ("estimator", "budget", "spp", "seed", "relmse", "mse", "mare",
               "kernel_seconds", "wall_seconds", "efficiency")

METRIC_TEXT = """\
- relMSE = mean over pixels and channels of (x - ref)^2 / (ref^2 + 0.01);
- MSE = mean over pixels and channels of (x - ref)^2;
- MARE (mean absolute relative error) = mean over pixels and channels of
  |x - ref| / (|ref| + 0.01);
- efficiency = 1 / (relMSE x wall seconds) (larger is better);
- time to target: the wall seconds at which relMSE first reaches the target, linear
  interpolation of log relMSE against log seconds between the two measured budgets around
  it; never extrapolated: "not reached" past the largest budget, and "<= t" when the
  smallest budget already reaches it (t is then only an upper bound);
- a measured relMSE includes the reference's own error (for independent images, about the
  reference's estimated relMSE is added), hence the warning when that exceeds 1/10 of the
  smallest relMSE measured. The estimate, mean(var / (ref^2 + 0.01)) from the reference's
  variance channels, misses rare events its samples did not see."""


def machine() -> dict:
    return {"node": platform.node(), "cpu_count": os.cpu_count(),
            "platform": platform.platform(), "processor": platform.processor() or None,
            "python": platform.python_version()}


def _fmt(v, unit: str = "") -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return format_number(v) + unit
    return f"{v}{unit}"


def _ttt(s: dict, key: str = "time_to_target") -> str:
    t, how = s[key], s[key + "_how"]
    if t is None:
        return "not reached"
    return ("<= " if how == "first-point" else "") + format_number(t) + " s"


def report_markdown(record: dict) -> str:
    """report.md from results.json's record."""
    m = record["machine"]
    ref = record["reference"]
    kind = record["budget_kind"]
    lines = [f"# Error against run time: {record['scene']}", ""]
    lines += [
        f"- machine: {m['node']} ({m['cpu_count']} CPUs, {m['platform']})",
        f"- device: {record['device']}",
        f"- scene: {record['scene']} ({record['width']}x{record['height']}, "
        f"{record['num_lights']} lights)",
        f"- options: {record['options_text']}",
        f"- budgets ({'wall seconds' if kind == 'seconds' else 'samples per pixel'}): "
        f"{', '.join(format_number(float(b)) for b in record['budgets'])}",
        f"- seeds: {record['seeds_text']}",
        f"- reference: {ref['description']}; its estimated relMSE: "
        f"{_fmt(ref['estimated_relmse'])}",
        f"- target relMSE: {format_number(record['target'])}",
        "",
    ]
    for w in record.get("warnings", []):
        lines += [f"> warning: {w}", ""]
    lines += ["## Ranked by time to target", "",
              "| rank | estimator | time to target (wall) | time to target (kernel) | "
              "relMSE at largest budget | efficiency at largest budget | spp/s |",
              "|---:|---|---:|---:|---:|---:|---:|"]
    for s in record["summary"]:
        lines.append(f"| {s['rank']} | {s['estimator']} | {_ttt(s)} | "
                     f"{_ttt(s, 'kernel_time_to_target')} | {_fmt(s['final_relmse'])} | "
                     f"{_fmt(s['final_efficiency'])} | {_fmt(s['spp_per_second'])} |")
    lines += ["", "## Every render", "",
              "| estimator | budget | spp | seed | relMSE | MSE | MARE | kernel s | wall s | "
              "efficiency | relMSE share of worst 0.1 % pixels |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in record["rows"]:
        lines.append(f"| {r['estimator']} | {_fmt(r['budget'])} | {r['spp']} | {r['seed']} | "
                     f"{_fmt(r['relmse'])} | {_fmt(r['mse'])} | {_fmt(r['mare'])} | "
                     f"{_fmt(r['kernel_seconds'])} | {_fmt(r['wall_seconds'])} | "
                     f"{_fmt(r['efficiency'])} | {_fmt(r.get('relmse_top_share'))} |")
    lines += ["", "## Definitions", "", METRIC_TEXT, ""]
    figs = [f for f in ("error_vs_time.png", "crops.png") if f in record.get("files", [])]
    if figs:
        lines += ["## Figures", ""]
        lines += [f"![{f}]({f})" for f in figs]
        if record.get("crops"):
            c = record["crops"]
            lines += ["", f"Crops: x={c['x']}, y={c['y']}, {c['w']}x{c['h']} pixels, each "
                          f"estimator's render closest to {format_number(c['time'])} s."]
        lines.append("")
    if record.get("skipped"):
        lines += ["## Skipped", ""] + [f"- {s}" for s in record["skipped"]] + [""]
    return "\n".join(lines)


def ranked_table_markdown(summary: list[dict]) -> str:
    """Just the ranked table (for the README)."""
    out = ["| rank | estimator | time to target (wall) | relMSE at largest budget | "
           "efficiency at largest budget | spp/s |", "|---:|---|---:|---:|---:|---:|"]
    for s in summary:
        out.append(f"| {s['rank']} | {s['estimator']} | {_ttt(s)} | {_fmt(s['final_relmse'])} | "
                   f"{_fmt(s['final_efficiency'])} | {_fmt(s['spp_per_second'])} |")
    return "\n".join(out)
