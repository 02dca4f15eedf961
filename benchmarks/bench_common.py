"""What the benchmark sections share: the result shape run.py collects, medians over
repeats, the machine's description, and markdown tables.

A section is a module with `run(quick: bool) -> dict`, the dict being

    {"title": str, "rows": [dict, ...], "notes": [str, ...], "unavailable": [str, ...]}

and optionally "tables": [{"title": str, "rows": [...]}, ...] for further tables, plus
anything else worth keeping in the JSON: rows are flat dicts whose keys are the table's
columns (markdown-ready values: numbers or short strings); notes say how the figures were
taken; `unavailable` names each peer or part that could not run, and why.
"""

from __future__ import annotations

import os
import platform
import statistics
import time


def section(title: str, rows=None, notes=None, unavailable=None, **extra) -> dict:
    return {"title": title, "rows": list(rows or []), "notes": list(notes or []),
            "unavailable": list(unavailable or []), **extra}


def median(values) -> float:
    return float(statistics.median(values))


def interleaved(fns: dict, repeats: int, warmup: int = 1) -> dict:
    """Time several callables turn about (a, b, a, b, ...), so that a change in the machine's
    load falls on all of them alike. Each is called `warmup` times untimed first. Returns
    {name: {"wall": [seconds...], "cpu": [process CPU seconds...], "results": [...]}}."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    out = {name: {"wall": [], "cpu": [], "results": []} for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            result = fn()
            out[name]["wall"].append(time.perf_counter() - t0)
            out[name]["cpu"].append(time.process_time() - c0)
            out[name]["results"].append(result)
    return out


def load_average() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def machine() -> dict:
    return {"host": platform.node(), "cpus": os.cpu_count(), "machine": platform.machine(),
            "python": platform.python_version(), "load_average": load_average(),
            "when": time.strftime("%Y-%m-%d %H:%M:%S")}


def fmt(v) -> str:
    """A table cell: 4 significant digits for floats, thousands separators for big ints."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}" if abs(v) >= 10_000 else str(v)
    if isinstance(v, float):
        if v != v:
            return "—"
        if v == 0 or 1e-3 <= abs(v) < 1e6:
            return f"{v:.4g}"
        return f"{v:.3e}"
    return str(v).replace("|", "\\|")


def markdown_table(rows: list[dict]) -> str:
    if not rows:
        return ""
    cols = list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(cols) + " |",
             "|" + "|".join("---" if i == 0 else "---:" for i in range(len(cols))) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(c)) for c in cols) + " |")
    return "\n".join(lines)


def section_markdown(result: dict) -> str:
    out = [f"## {result['title']}", ""]
    table = markdown_table(result.get("rows", []))
    if table:
        out += [table, ""]
    for extra in result.get("tables", []):
        out += [f"{extra['title']}:", "", markdown_table(extra["rows"]), ""]
    for n in result.get("notes", []):
        out.append(f"- {n}")
    for u in result.get("unavailable", []):
        out.append(f"- not run: {u}")
    return "\n".join(out).rstrip() + "\n"


def print_and_save(result: dict, json_path: str | None) -> int:
    """A section script's ending: its markdown on stdout, its record in json_path if given."""
    import json
    from pathlib import Path
    print(section_markdown(result))
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=2) + "\n")
    return 0
