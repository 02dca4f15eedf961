"""No lost work: an interrupted render writes what it has (marked partial) with its float64
accumulators, and `render --resume` finishes it bit for bit as an uninterrupted render."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from manylights.renderer.output import RESUME_ATTRIBUTE, read_accumulators, read_exr, resume_path
from manylights.renderer.passes import Renderer
from manylights.renderer.loop import render
from manylights.scene.mitsuba_xml import load_scene

from processes import catches

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "manylights", *map(str, args)],
                          capture_output=True, text=True, timeout=300, **kw)


def small_cornell(tmp_path, width=32, height=24, name="cornell-small.xml", extra=""):
    text = CORNELL.read_text().replace('name="width" value="256"', f'name="width" value="{width}"')
    text = text.replace('name="height" value="256"', f'name="height" value="{height}"')
    p = tmp_path / name
    p.write_text(text + extra)
    return p


def test_library_resume_is_bit_identical(tmp_path):
    scene = load_scene(small_cornell(tmp_path))
    r = Renderer(scene, "power")
    full = render(scene, spp=12, seed=5, pass_size=2, renderer=r)
    calls = []
    part = render(scene, spp=12, seed=5, pass_size=2, renderer=r,
                  should_stop=lambda: calls.append(1) or len(calls) >= 2)
    assert part.partial and part.metadata["spp"] == 4
    done = render(scene, spp=12, seed=5, pass_size=3, renderer=r,
                  accumulator=part.accumulator, start_sample=4)
    assert not done.partial and done.metadata["spp"] == 12
    for a, b in ((full.mean, done.mean), (full.variance, done.variance),
                 (full.samples, done.samples)):
        assert np.array_equal(a, b)


def test_sigterm_writes_partial_and_resume_matches_uninterrupted(tmp_path):
    scene = small_cornell(tmp_path)
    out = tmp_path / "out.exr"
    proc = subprocess.Popen([sys.executable, "-m", "manylights", "render", str(scene), "-q",
                             "--spp", "100000", "--pass-size", "1", "--seed", "3", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not catches(proc.pid, signal.SIGTERM):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120, "the render never installed its SIGTERM handler"
        time.sleep(0.05)
    time.sleep(1.0)          # let it compile and render a few passes
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err   # 128 + SIGTERM: stopped, partial output written
    ch, meta = read_exr(out)
    assert meta["manylights:partial"] == 1
    done = int(meta["manylights:spp"])
    assert 1 <= done < 100000
    assert np.all(ch["samples"] == done)
    side = out.parent / meta[RESUME_ATTRIBUTE]
    assert side == resume_path(out) and side.is_file()
    acc, record = read_accumulators(side)
    assert record["next_sample"] == done and record["seed"] == 3
    assert np.array_equal(acc.mean().reshape(24, 32, 3).astype(np.float32),
                          np.stack([ch["R"], ch["G"], ch["B"]], axis=2))
    assert not list(tmp_path.glob(".*partial*"))       # no temporary left behind

    spp = done + 7
    res = cli("render", scene, "-q", "--resume", out, "--spp", spp, "--pass-size", "3")
    assert res.returncode == 0, res.stderr
    ref = tmp_path / "ref.exr"
    res = cli("render", scene, "-q", "--spp", spp, "--seed", 3, "--pass-size", 4, "-o", ref)
    assert res.returncode == 0, res.stderr
    a, ma = read_exr(out)
    b, mb = read_exr(ref)
    assert ma["manylights:partial"] == 0 and int(ma["manylights:spp"]) == spp
    assert RESUME_ATTRIBUTE not in ma and not side.exists()
    for name in ("R", "G", "B", "variance.R", "variance.G", "variance.B", "samples"):
        assert np.array_equal(a[name], b[name]), name


@pytest.fixture(scope="module")
def partial_render(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("partial")
    scene = small_cornell(tmp, 16, 12)
    sc = load_scene(scene)
    calls = []
    result = render(sc, "uniform", spp=8, seed=0, pass_size=2,
                    should_stop=lambda: calls.append(1) or len(calls) >= 1)
    assert result.partial
    # Write it as the CLI would (same helper).
    from manylights.cli import _write_exr_resumable, build_parser, render_options
    args = build_parser().parse_args(["render", str(scene), "-o", str(tmp / "p.exr")])
    _write_exr_resumable(tmp / "p.exr", result, args, render_options(args))
    return tmp, scene


def one_line_exit_2(res):
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("manylights: error:"), res.stderr
    assert "Traceback" not in res.stderr


def test_resume_a_complete_render_is_an_error(partial_render, tmp_path):
    tmp, scene = partial_render
    full = tmp_path / "full.exr"
    assert cli("render", scene, "-q", "--spp", 2, "-o", full, "--no-png").returncode == 0
    before = full.read_bytes()
    res = cli("render", scene, "-q", "--resume", full)
    one_line_exit_2(res)
    assert "not a partial render" in res.stderr
    assert full.read_bytes() == before


@pytest.mark.parametrize("change, needle", [
    (("--estimator", "power"), "other options (estimator)"),
    (("--seed", "9"), "--seed 0"),
    (("--spp", "2"), "already has"),
    (("scene",), "different scene"),
])
def test_resume_with_other_scene_or_options_is_an_error(partial_render, change, needle):
    tmp, scene = partial_render
    p = tmp / "p.exr"
    before = p.read_bytes()
    args = ["render", scene, "-q", "--resume", p]
    if change == ("scene",):
        args[1] = small_cornell(tmp, 16, 12, name="other.xml", extra="<!-- changed -->\n")
    else:
        args += list(change)
    res = cli(*args)
    one_line_exit_2(res)
    assert needle in res.stderr, res.stderr
    assert p.read_bytes() == before and resume_path(p).is_file()
