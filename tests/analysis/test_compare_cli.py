"""`manylights compare` and `manylights variance` from the command line: warm timings that grow
with the budget on a fresh kernel cache, convergence slopes near -1, every output file,
variants as their own curves, bad references as one-line errors with exit status 2, and a
command line that starts without matplotlib."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from analysis_helpers import run, small_cornell
from manylights.renderer.output import read_exr

W, H = 24, 16
BUDGETS = [1, 2, 4, 8, 16]
FIGURES = ["crops", "error_maps", "error_vs_kernel_time", "error_vs_time", "flip_maps",
           "variance_maps"]
FILES = sorted([f"{f}.{x}" for f in FIGURES for x in ("pdf", "png")]
               + ["points.csv", "report.html", "report.md", "results.csv", "results.json"])


@pytest.fixture
def tiny(tmp_path):
    return small_cornell(tmp_path, W, H)


# ------------------------------------------------- the first run on a fresh kernel cache

def test_first_compare_times_grow_with_the_budget(first_compare):
    """The 1-spp point once took 0.38 s and the 2-spp one 0.04 s: the first render of each
    estimator compiled its program. Now every program is built and warmed before anything is
    timed, so on an empty kernel cache the mean time per point grows with the budget (each
    budget doubles the samples), and the compile and warm-up seconds stand apart."""
    _, out, _, _ = first_compare
    rec = json.loads((out / "results.json").read_text())
    assert rec["budgets"] == BUDGETS and rec["runs"] == 4
    for name in ("uniform", "power"):
        pts = [p for p in rec["points"] if p["estimator"] == name]
        assert [p["budget"] for p in pts] == BUDGETS
        for key in ("wall_seconds", "kernel_seconds"):
            t = [p[key] for p in pts]
            assert all(a < b for a, b in zip(t, t[1:])), (name, key, t)
        setup = rec["setup"][name]
        # Building from an empty cache and the first launch's code generation take far more
        # than a warm 1-spp render: had either been inside a point, it would show here.
        assert setup["compile_seconds"] > 0 and setup["warmup_seconds"] > 0
        assert setup["compile_seconds"] + setup["warmup_seconds"] > 5 * pts[0]["wall_seconds"]
        first_rows = [r for r in rec["rows"] if r["estimator"] == name and r["budget"] == 1]
        # A compile inside a run would cost about 50x a warm 2-spp render; load spikes ~2x.
        assert max(r["wall_seconds"] for r in first_rows) < pts[1]["wall_seconds"] * 10


def _slopes_within(rec, key):
    for s in rec["summary"]:
        assert -1.3 <= s[key] <= -0.7, (s["estimator"], key, s[key])
        assert s[key + "_lo"] <= s[key] <= s[key + "_hi"]


def test_first_compare_kernel_slopes_are_near_minus_one(first_compare):
    """Unbiased estimators: relMSE ~ 1 / samples and time ~ samples, so log relMSE against
    log seconds has slope -1; within [-1.3, -0.7] on the device's seconds. A noisy reference
    would flatten it, so the reference's own error is checked to be small."""
    _, out, _, _ = first_compare
    rec = json.loads((out / "results.json").read_text())
    _slopes_within(rec, "kernel_slope")
    assert rec["reference"]["estimated_relmse"] < min(p["relmse"] for p in rec["points"]) / 10


def test_compare_writes_every_file(first_compare):
    scene, out, r, _ = first_compare
    assert sorted(p.name for p in out.iterdir()) == FILES  # and no temporary files
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["estimator", "budget", "run", "spp", "seed", "relmse", "mse",
                             "mare", "flip", "kernel_seconds", "wall_seconds", "efficiency"]
    assert len(rows) == 2 * 5 * 4
    # Rendered run by run, each estimator and budget in turn; seeds by estimator, budget, run.
    assert [(x["estimator"], x["budget"], x["run"]) for x in rows[:6]] == [
        ("uniform", "1", "0"), ("uniform", "2", "0"), ("uniform", "4", "0"),
        ("uniform", "8", "0"), ("uniform", "16", "0"), ("power", "1", "0")]
    seeds = {(x["estimator"], int(x["budget"]), int(x["run"])): int(x["seed"]) for x in rows}
    assert seeds[("uniform", 1, 0)] == 10 and seeds[("uniform", 1, 3)] == 13
    assert seeds[("uniform", 2, 0)] == 14 and seeds[("power", 1, 0)] == 30
    assert sorted(seeds.values()) == list(range(10, 50))
    for x in rows:
        assert x["spp"] == x["budget"]
        for k in ("relmse", "mse", "mare", "flip", "kernel_seconds", "wall_seconds",
                  "efficiency"):
            assert float(x[k]) > 0, (k, x)
        assert float(x["flip"]) < 1
        assert float(x["efficiency"]) == pytest.approx(
            1 / (float(x["relmse"]) * float(x["wall_seconds"])))
    with open(out / "points.csv", newline="") as f:
        points = list(csv.DictReader(f))
    assert len(points) == 10
    for p in points:
        lo, m, hi = (float(p[k]) for k in ("relmse_lo", "relmse", "relmse_hi"))
        assert 0 <= lo < m < hi and int(p["runs"]) == 4
        runs = [float(x["relmse"]) for x in rows
                if (x["estimator"], x["budget"]) == (p["estimator"], p["budget"])]
        assert m == pytest.approx(np.mean(runs))

    rec = json.loads((out / "results.json").read_text())
    assert rec["reference"]["source"] == "rendered" and rec["reference"]["seed"] == 50
    assert rec["machine"]["cpu_count"] >= 1 and rec["device"]
    assert {s["rank"] for s in rec["summary"]} == {1, 2}
    for s in rec["summary"]:
        assert s["setup_seconds"] > 0 and s["final_flip"] > 0
    assert set(rec["equal_time"]["picks"]) == {"uniform", "power"}

    import OpenImageIO as oiio
    for f in FIGURES:
        spec = oiio.ImageInput.open(str(out / f"{f}.png")).spec()
        assert spec.nchannels in (3, 4) and spec.width > 300 and spec.height > 150, f
        assert (out / f"{f}.pdf").read_bytes()[:5] == b"%PDF-"

    md = (out / "report.md").read_text()
    for text in ("Ranked by time to target", "uniform", "power", "machine:", "CPUs",
                 "device:", "seeds:", "reference:", "estimated relMSE", "relMSE =",
                 "95 %", "set-up", "slope", "FLIP", "At equal time", "warm"):
        assert text in md, text
    assert "| rank | estimator |" in r.stdout  # the ranked table is printed too


def test_compare_relmse_falls_with_budget(first_compare):
    _, out, _, _ = first_compare
    pts = json.loads((out / "results.json").read_text())["points"]
    for name in ("uniform", "power"):
        rel = {p["budget"]: p["relmse"] for p in pts if p["estimator"] == name}
        # Unbiased: relMSE ~ 1/spp, 16x from 1 to 16 spp; asking for 8x cannot flake.
        assert rel[16] < rel[1] / 8, (name, rel)
        flip = {p["budget"]: p["flip"] for p in pts if p["estimator"] == name}
        assert flip[16] < flip[1], (name, flip)


# ----------------------------------------------------------------------------- variants

def test_variants_are_curves_and_rows_named_as_written(tiny, tmp_path):
    out = tmp_path / "out"
    spec = "tree,ris:candidates=4,ris:candidates=16:source=tree"
    r = run("compare", tiny, "--estimators", spec, "--budgets", "1,4", "--runs", 2,
            "--reference-spp", 16, "-q", "-o", out)
    assert r.returncode == 0, r.stderr
    rec = json.loads((out / "results.json").read_text())
    names = spec.split(",")
    assert [v["label"] for v in rec["variants"]] == names
    opts = {v["label"]: v["options"] for v in rec["variants"]}
    assert opts["ris:candidates=4"]["candidates"] == 4
    assert opts["ris:candidates=4"]["ris_source"] == "power"
    assert opts["ris:candidates=16:source=tree"]["candidates"] == 16
    assert opts["ris:candidates=16:source=tree"]["ris_source"] == "tree"
    assert sorted(s["estimator"] for s in rec["summary"]) == sorted(names)
    assert [p["estimator"] for p in rec["points"]] == [n for n in names for _ in range(2)]
    assert {r["base_estimator"] for r in rec["rows"]} == {"tree", "ris"}
    # Different options, different images: the variants are not one render relabelled.
    rel = {(x["estimator"], x["budget"], x["run"]): x["relmse"] for x in rec["rows"]}
    assert rel[("ris:candidates=4", 4, 0)] != rel[("ris:candidates=16:source=tree", 4, 0)]
    md = (out / "report.md").read_text()
    assert all(f"| {n} |" in md for n in names)


# ----------------------------------------------------------------------- bad input

def _write_exr(path, rgb):
    import OpenImageIO as oiio
    rgb = np.asarray(rgb, np.float32)
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(rgb.shape[1], rgb.shape[0], 3, oiio.FLOAT)
    assert out.open(str(path), spec) and out.write_image(rgb)
    out.close()


def _one_line_error(r):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def test_wrong_size_reference_is_one_line_error(tiny, tmp_path):
    ref = tmp_path / "small-ref.exr"
    _write_exr(ref, np.ones((8, 8, 3)))
    r = run("compare", tiny, "--estimators", "uniform", "--budgets", "1", "--reference", ref,
            "-o", tmp_path / "out")
    line = _one_line_error(r)
    assert "small-ref.exr" in line and "8x8" in line and f"{W}x{H}" in line, line
    assert not (tmp_path / "out").exists()  # nothing written


def test_reference_with_nan_is_one_line_error(tiny, tmp_path):
    ref = tmp_path / "nan-ref.exr"
    img = np.ones((H, W, 3))
    img[3, 5, 1] = np.nan
    _write_exr(ref, img)
    r = run("compare", tiny, "--estimators", "uniform", "--budgets", "1", "--reference", ref,
            "-o", tmp_path / "out")
    line = _one_line_error(r)
    assert "nan-ref.exr" in line and "non-finite" in line, line
    assert not (tmp_path / "out").exists()


def test_bad_arguments_are_one_line_errors(tiny, tmp_path):
    for args, words in (
            (["--estimators", "nosuch"], "nosuch"),
            (["--estimators", "uniform", "--budgets", "1.5"], "1.5"),
            (["--estimators", "uniform", "--runs", "0"], "--runs"),
            (["--estimators", "ris:colour=red"], "colour"),
            (["--estimators", "ris:candidates=many"], "many"),
            (["--estimators", "ris:candidates=0"], "candidates"),
            (["--estimators", "ris:candidates"], "key=value"),
            (["--estimators", "uniform", "--reference", tmp_path / "missing.exr"],
             "missing.exr")):
        line = _one_line_error(run("compare", tiny, *args, "-o", tmp_path / "out"))
        assert line.startswith("manylights: error:") and words in line, (args, line)
    assert not (tmp_path / "out").exists()


def test_compare_against_a_reference_file_from_render(tiny, tmp_path):
    ref = tmp_path / "ref.exr"
    r = run("render", tiny, "--estimator", "all", "--spp", 32, "--seed", 1000, "-o", ref,
            "--quiet")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "out"
    r = run("compare", tiny, "--estimators", "power", "--budgets", "2,8", "--runs", 1,
            "--reference", ref, "--target", "0.5", "-q", "-o", out)
    assert r.returncode == 0, r.stderr
    rec = json.loads((out / "results.json").read_text())
    assert rec["reference"]["source"] == "file" and rec["reference"]["spp"] == 32
    assert "manylights EXR" in rec["reference"]["description"]
    assert rec["reference"]["estimated_relmse"] > 0
    assert sorted(p.name for p in out.iterdir()) == FILES
    # One run: no interval anywhere, and the tables say so with a dash rather than a number.
    assert all(p["relmse_lo"] is None for p in rec["points"])
    assert rec["summary"][0]["slope_lo"] is None


# ----------------------------------------------------------------------------- variance

def test_variance_command_writes_maps_with_warm_timings(tiny, tmp_path):
    out = tmp_path / "var"
    r = run("variance", tiny, "--estimator", "power", "--spp", 8, "--runs", 4, "--seed", 3,
            "-q", "-o", out)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["ratio.pdf", "ratio.png", "relvar.pdf", "relvar.png", "variance.exr",
         "variance.json", "variance.pdf", "variance.png"])
    ch, meta = read_exr(out / "variance.exr")
    expect = {"R", "G", "B"} | {f"{n}.{c}" for n in ("variance", "relvar", "across", "ratio")
                                for c in "RGB"}
    assert set(ch) == expect
    assert ch["R"].shape == (H, W) and all(np.isfinite(v).all() for v in ch.values())
    assert meta["manylights:estimator"] == "power" and meta["manylights:seed"] == 3
    rec = json.loads((out / "variance.json").read_text())
    assert rec["seeds"] == [3, 4, 5, 6] and rec["summary"]["ratio_bound"] > 0
    assert rec["summary"]["ratio_mean"] is not None
    assert rec["setup_seconds"] > 0 and rec["warmup_seconds"] > 0
    assert len(rec["run_wall_seconds"]) == 4
    assert rec["wall_seconds"] == pytest.approx(sum(rec["run_wall_seconds"]))
    assert rec["files"]["relvar_png"] == "relvar.png"
    # relvar = variance / (mean^2 + 0.01), channel by channel.
    m, v = ch["G"].astype(np.float64), ch["variance.G"].astype(np.float64)
    assert np.allclose(ch["relvar.G"], v / (m * m + 1e-2), rtol=1e-5, atol=1e-12)
    import OpenImageIO as oiio
    png = oiio.ImageInput.open(str(out / "relvar.png"))
    assert "relvar" in png.spec().get_string_attribute("manylights:shows")

    r = run("variance", tiny, "--spp", 1, "-o", tmp_path / "v1")
    assert "at least 2" in _one_line_error(r)


# ------------------------------------------------------------------------------ start-up

def test_command_line_starts_without_matplotlib_or_flip():
    code = ("import sys; from manylights.cli import build_parser; "
            "build_parser().parse_args(['compare', 'x.xml', '--estimators', 'uniform', "
            "'-o', 'o']); print(sorted(m for m in ('matplotlib', 'flip_evaluator', "
            "'pyopencl') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout
