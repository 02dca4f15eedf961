"""`manylights compare` and `manylights variance` from the command line: every output file,
relMSE falling with the budget, bad references as one-line errors with exit status 2."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from manylights.renderer.output import read_exr

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"
W, H = 24, 16


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "manylights", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def tiny_cornell(folder: Path) -> Path:
    """cornell-36 at 24x16 with the emitters hidden from the camera. At this size a pixel
    that sees a sliver of a small emitter is hit rarely and hard by camera rays, the same
    for every estimator; hiding them leaves the light-selection noise the test is about
    (and keeps a 64-spp reference quiet enough)."""
    text = CORNELL.read_text()
    text = text.replace('name="width" value="256"', f'name="width" value="{W}"')
    text = text.replace('name="height" value="256"', f'name="height" value="{H}"')
    text = text.replace('<integrator type="direct"/>',
                        '<integrator type="direct"><boolean name="hide_emitters" value="true"/>'
                        '</integrator>')
    assert f'value="{W}"' in text and "hide_emitters" in text
    p = folder / "cornell-tiny.xml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compare")
    scene = tiny_cornell(tmp)
    out = tmp / "out"
    r = run("compare", scene, "--estimators", "uniform,power", "--budgets", "1,4,16",
            "--reference-spp", 64, "--seed", 10, "-o", out)
    assert r.returncode == 0, r.stderr
    return scene, out, r


FILES = ["crops.png", "error_vs_time.png", "report.md", "results.csv", "results.json"]


def test_compare_writes_every_file(compared):
    scene, out, r = compared
    assert sorted(p.name for p in out.iterdir()) == FILES  # and no temporary files
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["estimator", "budget", "spp", "seed", "relmse", "mse", "mare",
                             "kernel_seconds", "wall_seconds", "efficiency"]
    assert [(x["estimator"], x["budget"]) for x in rows] == [
        ("uniform", "1"), ("uniform", "4"), ("uniform", "16"),
        ("power", "1"), ("power", "4"), ("power", "16")]
    assert [int(x["seed"]) for x in rows] == list(range(10, 16))
    for x in rows:
        assert x["spp"] == x["budget"]
        for k in ("relmse", "mse", "mare", "kernel_seconds", "wall_seconds", "efficiency"):
            assert float(x[k]) > 0, (k, x)
        assert float(x["efficiency"]) == pytest.approx(
            1 / (float(x["relmse"]) * float(x["wall_seconds"])))

    rec = json.loads((out / "results.json").read_text())
    assert rec["reference"]["source"] == "rendered" and rec["reference"]["seed"] == 16
    assert rec["reference"]["estimated_relmse"] > 0
    assert rec["machine"]["cpu_count"] >= 1 and rec["device"]
    assert [s["estimator"] for s in rec["summary"]] and len(rec["summary"]) == 2
    assert {s["rank"] for s in rec["summary"]} == {1, 2}

    import OpenImageIO as oiio
    for name in ("crops.png", "error_vs_time.png"):
        spec = oiio.ImageInput.open(str(out / name)).spec()
        assert spec.nchannels == 3 and spec.width > 100 and spec.height > 50, name

    md = (out / "report.md").read_text()
    for text in ("Ranked by time to target", "uniform", "power", "machine:", "CPUs",
                 "device:", "seeds:", "reference:", "estimated relMSE", "relMSE ="):
        assert text in md, text
    # The ranked table is printed too.
    assert "| rank | estimator |" in r.stdout


def test_compare_relmse_falls_with_budget(compared):
    _, out, _ = compared
    rows = json.loads((out / "results.json").read_text())["rows"]
    for name in ("uniform", "power"):
        rel = {r["budget"]: r["relmse"] for r in rows if r["estimator"] == name}
        # Unbiased: relMSE ~ 1/spp (16x from 1 to 16 spp; about 8x is seen on this heavy-
        # tailed scene). Asking for 3x cannot flake, and the images are deterministic.
        assert rel[16] < rel[1] / 3, (name, rel)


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


def test_wrong_size_reference_is_one_line_error(tmp_path):
    scene = tiny_cornell(tmp_path)
    ref = tmp_path / "small-ref.exr"
    _write_exr(ref, np.ones((8, 8, 3)))
    r = run("compare", scene, "--estimators", "uniform", "--budgets", "1", "--reference", ref,
            "-o", tmp_path / "out")
    line = _one_line_error(r)
    assert "small-ref.exr" in line and "8x8" in line and f"{W}x{H}" in line, line
    assert not (tmp_path / "out").exists()  # nothing written


def test_reference_with_nan_is_one_line_error(tmp_path):
    scene = tiny_cornell(tmp_path)
    ref = tmp_path / "nan-ref.exr"
    img = np.ones((H, W, 3))
    img[3, 5, 1] = np.nan
    _write_exr(ref, img)
    r = run("compare", scene, "--estimators", "uniform", "--budgets", "1", "--reference", ref,
            "-o", tmp_path / "out")
    line = _one_line_error(r)
    assert "nan-ref.exr" in line and "non-finite" in line, line
    assert not (tmp_path / "out").exists()


def test_bad_arguments_are_one_line_errors(tmp_path):
    scene = tiny_cornell(tmp_path)
    for args in (["--estimators", "nosuch"], ["--estimators", "uniform", "--budgets", "1.5"],
                 ["--estimators", "uniform", "--reference", tmp_path / "missing.exr"]):
        line = _one_line_error(run("compare", scene, *args, "-o", tmp_path / "out"))
        assert line.startswith("manylights: error:"), line
    assert not (tmp_path / "out").exists()


def test_compare_against_a_reference_file_from_render(tmp_path):
    scene = tiny_cornell(tmp_path)
    ref = tmp_path / "ref.exr"
    r = run("render", scene, "--estimator", "all", "--spp", 32, "--seed", 1000, "-o", ref,
            "--quiet")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "out"
    r = run("compare", scene, "--estimators", "power", "--budgets", "2,8", "--reference", ref,
            "--target", "0.5", "-q", "-o", out)
    assert r.returncode == 0, r.stderr
    rec = json.loads((out / "results.json").read_text())
    assert rec["reference"]["source"] == "file" and rec["reference"]["spp"] == 32
    assert "manylights EXR" in rec["reference"]["description"]
    assert rec["reference"]["estimated_relmse"] > 0
    assert sorted(p.name for p in out.iterdir()) == FILES


def test_variance_command_writes_maps(tmp_path):
    scene = tiny_cornell(tmp_path)
    out = tmp_path / "var"
    r = run("variance", scene, "--estimator", "power", "--spp", 8, "--runs", 4, "--seed", 3,
            "-q", "-o", out)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["ratio.png", "relvar.png", "variance.exr",
                                                     "variance.json", "variance.png"]
    ch, meta = read_exr(out / "variance.exr")
    expect = {"R", "G", "B"} | {f"{n}.{c}" for n in ("variance", "relvar", "across", "ratio")
                                for c in "RGB"}
    assert set(ch) == expect
    assert ch["R"].shape == (H, W) and all(np.isfinite(v).all() for v in ch.values())
    assert meta["manylights:estimator"] == "power" and meta["manylights:seed"] == 3
    rec = json.loads((out / "variance.json").read_text())
    assert rec["seeds"] == [3, 4, 5, 6] and rec["summary"]["ratio_bound"] > 0
    assert rec["summary"]["ratio_mean"] is not None
    # relvar = variance / (mean^2 + 0.01), channel by channel.
    m, v = ch["G"].astype(np.float64), ch["variance.G"].astype(np.float64)
    assert np.allclose(ch["relvar.G"], v / (m * m + 1e-2), rtol=1e-5, atol=1e-12)

    r = run("variance", scene, "--spp", 1, "-o", tmp_path / "v1")
    assert "at least 2" in _one_line_error(r)
