"""Shared fixtures of the analysis tests: one `manylights compare` run as a new user would
start it (a fresh kernel cache, default budgets and runs), which the CLI and the HTML report
tests both read."""

import os
import time

import pytest

from analysis_helpers import run, small_cornell


@pytest.fixture(scope="session")
def first_compare(tmp_path_factory):
    """`manylights compare` at the default budgets (1..16 spp) and runs (4) on a 128x128
    cornell-36, in a process whose PoCL kernel cache is empty: every program is compiled in
    this run. 128x128 because a render's fixed cost (a kernel launch, the sums read back) is
    there about one sample's cost per pixel or less (at full size less still); an 8-spp `all`
    reference has an estimated relMSE about 1/40 of the smallest measured."""
    tmp = tmp_path_factory.mktemp("first-compare")
    scene = small_cornell(tmp, 128, 128)
    cache = tmp / "pocl-cache"
    cache.mkdir()
    env = dict(os.environ, POCL_CACHE_DIR=str(cache))
    out = tmp / "out"
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    r = run("compare", scene, "--estimators", "uniform,power", "--reference-spp", 8,
            "--seed", 10, "-o", out, env=env)
    seconds = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr
    assert any(cache.iterdir()), "the run did not use the fresh kernel cache"
    # The load average (one minute) before and after: the larger says how busy the machine
    # was while the run's clocks ran.
    return scene, out, r, {"seconds": seconds, "load": max(load_before, os.getloadavg()[0]),
                           "cpus": os.cpu_count() or 1}
