"""Bad input not covered by test_scene_parser.py, test_cli.py and test_compare_cli.py: a
one-line error that says what and where, exit status 2, no traceback, nothing written."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"


def run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "manylights", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def small_cornell(folder: Path, camera: str | None = None) -> Path:
    text = CORNELL.read_text().replace('name="width" value="256"', 'name="width" value="16"')
    text = text.replace('name="height" value="256"', 'name="height" value="12"')
    if camera is not None:
        text = re.sub(r'<transform name="to_world">.*?</transform>', camera, text, count=1,
                      flags=re.S)
    p = folder / "scene.xml"
    p.write_text(text)
    return p


def one_line_error(r) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith("manylights: error:"), lines[0]
    return lines[0]


def written(folder: Path, keep=("scene.xml",)):
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


@pytest.fixture
def work(tmp_path):
    small_cornell(tmp_path)
    return tmp_path


@pytest.mark.parametrize("args, message", [
    (["--spp", str(5 * 10**9)], "at most 2^32"),            # absurd: fails now, not at 2^32
    (["--seed", "-1"], "32 bits"),
    (["--seed", str(2**32)], "32 bits"),
    (["--device", "nonexistent"], "no OpenCL device matches 'nonexistent'"),
    (["--shadow-rays", "0"], "shadow_rays must be in 1..1024"),
    (["--candidates", "0"], "candidates must be in 1..4096"),
    (["--max-depth", "0"], "max_depth must be -1"),
    (["-D", "novalue"], "-D expects name=value"),
    (["-o", "out.png"], "must be an .exr file"),
    (["--resume", "missing.exr"], "missing.exr: no such file to resume"),
    (["--adaptive", "-1"], "adaptive target"),
    (["--adaptive", "0.1", "--pilot-spp", "1"], "pilot needs at least 2"),
    (["--regions", "missing.toml"], "missing.toml"),
])
def test_render_arguments(work, args, message):
    line = one_line_error(run("render", "scene.xml", "-q", *args, cwd=work))
    assert message in line, line
    assert written(work) == []


@pytest.mark.parametrize("camera, message", [
    ('<transform name="to_world"><scale value="0"/></transform>', "without scale"),
    ('<transform name="to_world"><lookat origin="0 0 0" target="0 1 0" up="0 1 0"/></transform>',
     "up must not be parallel"),
    ('<transform name="to_world"><matrix value="1 0 0 0 0 1 0 0 0 0 0 0 0 0 0 1"/></transform>',
     "without scale"),
    ('<transform name="to_world"><matrix value="1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 0"/></transform>',
     "projective"),
    ('<transform name="to_world"><translate x="nan"/></transform>', "not a finite number"),
])
def test_singular_camera(tmp_path, camera, message):
    small_cornell(tmp_path, camera)
    line = one_line_error(run("render", "scene.xml", "-q", cwd=tmp_path))
    assert message in line and re.search(r"scene\.xml:\d+:", line), line
    assert written(tmp_path) == []


def test_missing_mesh_file_writes_nothing(tmp_path):
    text = small_cornell(tmp_path).read_text().replace(
        "</scene>", '<shape type="obj"><string name="filename" value="gone.obj"/></shape>\n</scene>')
    (tmp_path / "scene.xml").write_text(text)
    line = one_line_error(run("render", "scene.xml", "-q", cwd=tmp_path))
    assert "gone.obj" in line and "scene.xml:" in line, line
    assert written(tmp_path) == []


@pytest.mark.parametrize("args, message", [
    (["generate", "-n", "0", "-o", "g.xml"], "lights must be in 1..10^6"),
    (["generate", "--light-size", "-1", "-o", "g.xml"], "light size"),
    (["generate", "--occluded", "2", "-o", "g.xml"], "occluded share"),
    (["variance", "scene.xml", "--spp", "2", "--runs", "0", "-o", "v"], "--runs"),
    (["stability", "-o", "scene.xml"], "not a folder"),
])
def test_other_commands(work, args, message):
    line = one_line_error(run(*args, cwd=work))
    assert message in line, line
    assert written(work) == []


def test_non_finite_exposure(work):
    """A NaN exposure would write a PNG of undefined pixels (np.clip keeps NaN)."""
    line = one_line_error(run("render", "scene.xml", "-q", "--spp", "1", "--exposure", "nan",
                              cwd=work))
    assert "exposure" in line
    assert written(work) == []
