"""The kernel sources are package data found through importlib.resources, from this
(editable) install and from a built wheel alike; .ci/run runs the README's test command."""

import os
import re
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from manylights.lights import registry as estimators
from manylights.renderer.program import COMMON_HEAD, cl_source

ROOT = Path(__file__).resolve().parents[2]


def all_cl_files():
    files = set(COMMON_HEAD) | {"lights/select_one.cl", "renderer/render_pass.cl", "integrators/direct.cl"}
    files |= {e.source for e in estimators.REGISTRY.values()}
    return sorted(files)


def test_sources_found_from_this_install():
    for f in all_cl_files():
        assert len(cl_source(f)) > 100, f


@pytest.mark.slow
def test_sources_found_from_a_built_wheel(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "--no-build-isolation", "-w", str(tmp_path), str(ROOT)], check=True)
    wheel = next(tmp_path.glob("manylights-*.whl"))
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        z.extractall(site)
    for f in all_cl_files():
        assert f"manylights/cl/{f}" in names, f
    code = ("import manylights, manylights.renderer.program as k, sys; "
            "assert manylights.__file__.startswith(sys.argv[1]), manylights.__file__; "
            f"[k.cl_source(f) for f in {all_cl_files()!r}]; print('ok')")
    # -S: no site initialisation, so the editable install's import hook is not loaded; the
    # dependencies are reached by appending site-packages as a plain path.
    purelib = sysconfig.get_paths()["purelib"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-S", "-c",
                          f"import sys; sys.path.insert(0, sys.argv[1]); sys.path.append({purelib!r}); "
                          + code, str(site)], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def readme_commands():
    text = (ROOT / "README.md").read_text()
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```(?:sh|bash)?\n(.*?)\n```", quick, re.S)


def test_readme_quick_start_is_two_commands_and_ci_runs_the_second():
    cmds = readme_commands()
    assert len(cmds) == 2 and all("\n" not in c for c in cmds), cmds
    assert "scenes/cornell-36.xml" in cmds[0] and "pytest" in cmds[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert cmds[1] in ci
