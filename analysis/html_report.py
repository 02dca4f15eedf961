"""report.html: the comparison as one self-contained page (every image inline as a base64
PNG, no script, no external file) for a browser: the ranked table, the plots, the crops at
equal time beside the reference, the variance, error and FLIP maps, the tables per budget,
the machine and the options. The same tables as report.md (analysis.report)."""

from __future__ import annotations

import base64
from html import escape
from pathlib import Path

from . import report

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222;
       padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.8em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; }
td { text-align: right; } td.text { text-align: left; }
th { background: #f2f2f2; }
dl { display: grid; grid-template-columns: max-content auto; gap: 0.2em 1em; }
dt { font-weight: 600; } dd { margin: 0; }
.warning { background: #fff4d6; border-left: 4px solid #e0a800; padding: 0.5em 1em; }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; }
figcaption { font-size: 0.9em; color: #555; }
pre { white-space: pre-wrap; background: #f8f8f8; padding: 0.8em; }
"""

# (file stem, heading, caption) of the figures, in page order.
FIGURES = [
    ("error_vs_time", "relMSE against wall time",
     "Mean relMSE over the runs at each budget against mean wall seconds per render; the "
     "band is the 95 % interval, the dashed line the target."),
    ("error_vs_kernel_time", "relMSE against kernel time",
     "The same against the device's kernel seconds."),
    ("crops", "Crops at equal time",
     "The region of largest error of each estimator's run-0 render at the budget closest to "
     "equal wall time, beside the reference."),
    ("variance_maps", "Relative variance at equal time",
     "Each pixel's variance of one render's mean, measured across the runs (with one run: "
     "from the render's own samples), over (reference^2 + 0.01), mean of R, G, B: its "
     "expected share of relMSE. One scale for all estimators."),
    ("error_maps", "Relative squared error at equal time",
     "(render - reference)^2 / (reference^2 + 0.01), mean of R, G, B, of the run-0 renders. "
     "One scale for all estimators."),
    ("flip_maps", "FLIP at equal time",
     "The FLIP error map of the run-0 renders against the reference (tone-mapped)."),
]


def _table(head, rows, text_columns=(1,)) -> str:
    out = ["<table>", "<tr>" + "".join(f"<th>{escape(h)}</th>" for h in head) + "</tr>"]
    for r in rows:
        cells = []
        for i, c in enumerate(r):
            cls = ' class="text"' if i in text_columns else ""
            cells.append(f"<td{cls}>{escape(c)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _image(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{escape(alt)}">'


def report_html(record: dict, folder) -> str:
    """The page, reading the figures' PNGs named in record['files'] from `folder`."""
    folder = Path(folder)
    files = set(record.get("files", []))
    et = record["equal_time"]
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             f"<title>Error against run time: {escape(record['scene'])}</title>",
             f"<style>{STYLE}</style>", "</head>", "<body>",
             f"<h1>Error against run time: {escape(record['scene'])}</h1>", "<dl>"]
    parts += [f"<dt>{escape(k)}</dt><dd>{escape(v)}</dd>" for k, v in report.about(record)]
    parts.append("</dl>")
    for w in record.get("warnings", []):
        parts.append(f'<p class="warning">warning: {escape(w)}</p>')
    parts += ["<h2>Ranked by time to target</h2>", _table(*report.ranked_table(record))]
    for stem, heading, caption in FIGURES:
        name = f"{stem}.png"
        if name not in files:
            continue
        if stem == "crops":
            caption += f" Equal time: {report.fmt(et['time'])} s."
        parts += [f"<h2>{escape(heading)}</h2>", "<figure>", _image(folder / name, heading),
                  f"<figcaption>{escape(caption)} (also {escape(stem)}.pdf)</figcaption>",
                  "</figure>"]
    parts += [f"<h2>At equal time (closest to {escape(report.fmt(et['time']))} s wall)</h2>",
              _table(*report.equal_time_table(record), text_columns=(0,)),
              "<h2>Mean over runs, per budget</h2>",
              _table(*report.points_table(record), text_columns=(0,)),
              "<p>Every render (each run, seed and time): results.csv, results.json.</p>",
              "<h2>Definitions</h2>", f"<pre>{escape(report.METRIC_TEXT)}</pre>",
              "</body>", "</html>", ""]
    return "\n".join(parts)
