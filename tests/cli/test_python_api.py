"""The Python face: manylights.load / render / compare / variance and Result, the README's
example run as written (on a small copy of its scene), and the face never shadowed by a
submodule."""

import importlib
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import manylights
from manylights.errors import ManylightsError
from manylights.renderer.output import read_exr

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"
sys.path.insert(0, str(Path(__file__).parent))
from test_layers import module_files  # noqa: E402


def small_cornell(folder: Path, width=24, height=16, name="cornell-small.xml") -> Path:
    text = CORNELL.read_text().replace('name="width" value="256"', f'name="width" value="{width}"')
    text = text.replace('name="height" value="256"', f'name="height" value="{height}"')
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_text(text)
    return p


def readme_python() -> str:
    """The ```python block of the README's `## Python` section."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Python\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)\n```", section, re.S)
    assert len(blocks) == 1, "the Python section has one python block"
    return blocks[0]


def test_readme_python_example_runs(tmp_path, monkeypatch):
    code = readme_python()
    scenes = re.findall(r'"(scenes/[\w.-]+\.xml)"', code)
    assert scenes, "the example loads a shipped scene"
    for s in scenes:   # the same file names, the scenes made small
        assert (ROOT / s).is_file(), s
        small_cornell(tmp_path / "scenes", name=Path(s).name)
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(code, "README.md (## Python)", "exec"), namespace)
    result = namespace["result"]
    assert isinstance(result, manylights.Result) and result.rgb.shape == (16, 24, 3)
    written = [Path(p) for p in re.findall(r'\.write\("([^"]+)"\)', code)]
    assert written and all(p.is_file() for p in written), written


def test_render_is_the_cli_render_bit_for_bit(tmp_path):
    scene_file = small_cornell(tmp_path)
    out = tmp_path / "cli.exr"
    r = subprocess.run([sys.executable, "-m", "manylights", "render", str(scene_file), "-q",
                        "--estimator", "power", "--spp", "3", "--seed", "7", "--mis", "off",
                        "--shadow-rays", "2", "-o", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    result = manylights.render(manylights.load(scene_file), "power", spp=3, seed=7, mis=False,
                               shadow_rays=2)
    cli, meta = read_exr(out)
    rgb = np.stack([cli[c] for c in "RGB"], axis=2)
    assert np.array_equal(rgb, result.rgb.astype(np.float32))
    assert np.array_equal(cli["samples"], result.samples.astype(np.float32))
    assert result.record["estimator"] == meta["manylights:estimator"] == "power"
    assert result.record["spp"] == 3 and result.record["seed"] == 7 and not result.partial
    mine = tmp_path / "api.exr"
    assert result.write(mine) == mine
    again, _ = read_exr(mine)
    for name, plane in cli.items():
        assert np.array_equal(again[name], plane), name


def test_result_writes_by_extension_and_shows_itself(tmp_path):
    result = manylights.render(small_cornell(tmp_path), "uniform", spp=2)
    png = result._repr_png_()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert int.from_bytes(png[16:20], "big") == 24 and int.from_bytes(png[20:24], "big") == 16
    result.write(tmp_path / "r.png", exposure=1.0)
    result.write(tmp_path / "r.json")
    assert (tmp_path / "r.png").stat().st_size > 0
    assert '"estimator": "uniform"' in (tmp_path / "r.json").read_text()
    with pytest.raises(ManylightsError, match=r"\.exr, \.png or \.json"):
        result.write(tmp_path / "r.tif")
    with pytest.raises(ManylightsError, match="region borders"):
        result.write(tmp_path / "r2.png", overlay=True)
    assert "uniform" in repr(result) and "2 spp" in repr(result)


def test_load_takes_defines_as_keywords(tmp_path):
    p = tmp_path / "s.xml"
    p.write_text(CORNELL.read_text().replace('name="width" value="256"', 'name="width" value="$w"')
                 .replace("<scene version=\"3.0.0\">",
                          '<scene version="3.0.0">\n<default name="w" value="256"/>', 1))
    assert "$w" in p.read_text() and '<default name="w"' in p.read_text()
    assert manylights.load(p).sensor.width == 256
    assert manylights.load(p, w=20).sensor.width == 20
    assert manylights.load(p, path="unused", w="12").sensor.width == 12   # 'path' is a define


def test_adaptive_and_regions_give_a_region_map(tmp_path):
    scene = manylights.load(small_cornell(tmp_path))
    a = manylights.render(scene, "power", spp=8, adaptive=0.5, pilot_spp=2)
    assert a.region is not None and a.region.shape == (16, 24)
    assert a.samples.min() >= 2 and a.samples.max() <= 8
    a.write(tmp_path / "a.exr")
    assert "region" in read_exr(tmp_path / "a.exr")[0]
    a.write(tmp_path / "a.png", overlay=True)
    f = manylights.render(scene, spp=4, regions=ROOT / "scenes" / "plans" / "foveated.toml")
    assert f.region is not None and len(f.record["regions"]) == 4
    with pytest.raises(ManylightsError, match="not both"):
        manylights.render(scene, regions=ROOT / "scenes" / "plans" / "foveated.toml",
                          adaptive=0.1)


def test_bad_keywords_are_one_line_errors(tmp_path):
    scene = manylights.load(small_cornell(tmp_path))
    from manylights.renderer.options import RenderOptions
    with pytest.raises(ManylightsError, match="not both"):
        manylights.render(scene, RenderOptions("power"), candidates=4)
    with pytest.raises(ManylightsError, match="unknown"):
        manylights.render(scene, "no-such-estimator")
    with pytest.raises(ManylightsError, match="mis"):
        manylights.render(scene, mis="maybe")
    with pytest.raises(TypeError):
        manylights.render(scene, candidate=4)   # a misspelt keyword is not ignored


def test_importing_manylights_is_cheap_and_the_face_is_lazy():
    code = ("import sys, manylights; "
            "print(sorted(m for m in ('manylights.api', 'pyopencl', 'OpenImageIO') "
            "if m in sys.modules)); manylights.render; print('manylights.api' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:2] == ["[]", "True"]


def test_no_submodule_rebinds_the_face():
    """Importing a submodule binds it as an attribute of its package: no module of the
    package may be named like a function of the face (manylights.renderer, not .render)."""
    names = [m for m in module_files() if not m.endswith("__main__")]
    for name in names:
        importlib.import_module(name)
    assert {"manylights.api", "manylights.api_analysis"} <= set(names)
    for face, module in manylights.FACE.items():
        defined = getattr(importlib.import_module(f"manylights.{module}"), face)
        assert getattr(manylights, face) is defined, face
        assert f"manylights.{face}" not in names, face
    assert callable(manylights.render) and manylights.render.__module__ == "manylights.api"
    assert callable(manylights.compare) and callable(manylights.variance)
    # The package of the renderer is manylights.renderer; the function stays the function.
    assert importlib.import_module("manylights.renderer") is not manylights.render
    assert manylights.render is importlib.import_module("manylights.api").render


def test_compare_returns_its_tables_and_writes_only_when_asked(tmp_path):
    scene = manylights.load(small_cornell(tmp_path / "s"))
    c = manylights.compare(scene, "power,tree", budgets=[1, 2], runs=2, reference_spp=8)
    assert [r["estimator"] for r in c.summary] and {r["estimator"] for r in c.rows} == {
        "power", "tree"}
    assert len(c.rows) == 2 * 2 * 2 and len(c.points) == 2 * 2
    assert all(np.isfinite(r["relmse"]) and r["relmse"] > 0 for r in c.rows)
    assert c.files is None and c.reference.spp == 8
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]      # nothing written
    assert "power" in c.table() and "tree" in c.table()
    out = tmp_path / "out"
    c2 = manylights.compare(scene, ["power"], budgets=[1], runs=1, reference_spp=4, output=out)
    assert "results.json" in c2.files and (out / "results.json").is_file()
    with pytest.raises(ManylightsError, match="not both"):
        manylights.compare(scene, reference=out / "x.exr", reference_spp=4)


def test_variance_returns_its_maps(tmp_path):
    scene = manylights.load(small_cornell(tmp_path / "s"))
    v = manylights.variance(scene, "power", spp=4, runs=2, seed=3)
    assert v.mean.shape == v.variance.shape == v.relvar.shape == v.across.shape == (16, 24, 3)
    assert v.seeds == [3, 4] and np.isfinite(v.summary["expected_relmse"])
    assert (v.variance >= 0).all() and v.ratio is not None
    one = manylights.variance(scene, "power", spp=4)
    assert one.across is None and one.ratio is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]      # nothing written
