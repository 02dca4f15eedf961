"""The command line: outputs and their metadata, one-line errors with exit status 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from manylights.renderer.output import read_exr

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "manylights", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def small_cornell(tmp_path, width=32, height=24):
    text = CORNELL.read_text().replace('name="width" value="256"', f'name="width" value="{width}"')
    text = text.replace('name="height" value="256"', f'name="height" value="{height}"')
    p = tmp_path / "cornell-small.xml"
    p.write_text(text)
    return p


def test_render_writes_exr_png_json_with_metadata(tmp_path):
    scene = small_cornell(tmp_path)
    out = tmp_path / "out.exr"
    r = run("render", scene, "--spp", 4, "--seed", 3, "-o", out, "--quiet")
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    channels, meta = read_exr(out)
    assert set(channels) == {"R", "G", "B", "variance.R", "variance.G", "variance.B", "samples"}
    assert channels["R"].shape == (24, 32)
    assert np.all(channels["samples"] == 4)
    assert all(np.isfinite(c).all() for c in channels.values())
    assert meta["manylights:estimator"] == "uniform" and meta["manylights:spp"] == 4
    assert meta["manylights:seed"] == 3 and meta["manylights:partial"] == 0
    for key in ("scene", "seconds", "device", "version"):
        assert f"manylights:{key}" in meta
    assert (tmp_path / "out.png").stat().st_size > 0
    rec = json.loads((tmp_path / "out.json").read_text())
    for key in ("scene", "estimator", "spp", "seed", "seconds", "device", "version",
                "kernel_seconds", "wall_seconds", "defines", "kernel_cache_key"):
        assert key in rec, key
    assert "-DESTIMATOR_UNIFORM" in rec["defines"] and "-DHAVE_LIGHT_PARALLELOGRAM" in rec["defines"]
    assert "-DHAVE_LIGHT_POINT" not in rec["defines"]  # what the scene lacks is left out
    # No temporary files are left beside the outputs.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cornell-small.xml", "out.exr",
                                                          "out.json", "out.png"]


def test_devices_lists_the_default(tmp_path):
    r = run("devices")
    assert r.returncode == 0 and "*" in r.stdout


BAD_SCENES = {
    "unsupported shape": ('<scene version="3.0.0"><sensor type="perspective"><float name="fov" '
                          'value="40"/></sensor>\n<shape type="sphere"/></scene>', 2),
    "malformed xml": ('<scene version="3.0.0">\n<sensor type="perspective">\n</scene>', 3),
    "unknown plugin": ('<scene version="3.0.0">\n<integrator type="volpath"/></scene>', 2),
}


@pytest.mark.parametrize("name", sorted(BAD_SCENES))
def test_bad_scene_is_one_line_exit_2_nothing_written(tmp_path, name):
    text, line = BAD_SCENES[name]
    scene = tmp_path / "bad.xml"
    scene.write_text(text)
    r = run("render", scene, "-o", tmp_path / "x.exr", cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"bad.xml:{line}:" in lines[0], lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.xml"]


@pytest.mark.parametrize("args", [["--spp", "0"], ["--estimator", "nope"],
                                  ["--pass-size", "-1"], ["-o", "missing-dir/x.exr"]])
def test_bad_arguments_are_one_line_exit_2(tmp_path, args):
    r = run("render", CORNELL, *args, cwd=tmp_path)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert list(tmp_path.iterdir()) == []


def test_missing_scene_file(tmp_path):
    r = run("render", tmp_path / "nope.xml", cwd=tmp_path)
    assert r.returncode == 2 and "nope.xml" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_srgb_curve_matches_colour_science():
    """The PNG preview's sRGB transfer function is colour-science's, to float64 rounding."""
    import colour

    from manylights.renderer.output import srgb_encode, to_srgb8
    x = np.concatenate([np.linspace(0, 1, 10001), [0.0031308, np.nextafter(0.0031308, 1)]])
    np.testing.assert_allclose(srgb_encode(x), colour.cctf_encoding(x, function="sRGB"),
                               rtol=1e-12, atol=1e-15)
    assert to_srgb8(np.array([[0.0, 0.18, 1.0, 4.0]])).tolist() == [[0, 118, 255, 255]]
