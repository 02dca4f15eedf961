"""Rendering on a Dask LocalCluster: the same image, bit for bit, as the single-process render,
a lost worker included."""

import os
import re
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from manylights.renderer.distributed import parse_cluster, render_distributed  # noqa: E402
from manylights.errors import ManylightsError  # noqa: E402
from manylights.renderer.loop import render  # noqa: E402
from manylights.scene.mitsuba_xml import load_scene  # noqa: E402

SCENE = Path(__file__).resolve().parents[2] / "scenes" / "cornell-36.xml"
SPP, PASS = 24, 3


@pytest.fixture(scope="module")
def scene():
    s = load_scene(SCENE)
    s.sensor.width, s.sensor.height = 40, 30
    return s


@pytest.fixture(scope="module")
def reference(scene):
    return render(scene, "uniform", spp=SPP, seed=7, pass_size=5)


@pytest.fixture(scope="module")
def client():
    from manylights.renderer.distributed import open_cluster
    with open_cluster("local:2") as c:
        c.wait_for_workers(2, timeout=60)
        yield c


def _same(a, b):
    assert np.array_equal(a.mean, b.mean)
    assert np.array_equal(a.variance, b.variance)
    assert np.array_equal(a.samples, b.samples)


def test_parse_cluster():
    assert parse_cluster("local") == ("local", 2)
    assert parse_cluster("local:3") == ("local", 3)
    assert parse_cluster("tcp://10.0.0.1:8786") == ("address", "tcp://10.0.0.1:8786")
    for bad in ("local:0", "local:x", "10.0.0.1:8786", ""):
        with pytest.raises(ManylightsError):
            parse_cluster(bad)


def test_same_image_as_single_process(scene, reference, client):
    res = render_distributed(scene, "uniform", client, spp=SPP, seed=7, pass_size=PASS)
    _same(res, reference)
    m = res.metadata
    assert m["spp"] == SPP and m["passes"] == SPP // PASS and not m["partial"]
    assert m["cluster_processes_used"] == 2  # both workers rendered passes
    assert m["shadow_rays"] == reference.metadata["shadow_rays"]
    assert "Portable Computing Language" in m["device"]


def test_learned_same_image_as_single_process(scene, client):
    """The learned estimator: its learning window is rendered on the client, the rest by
    the workers with the state it ends in; the image, shadow rays and learned state are the
    single-process render's, and a resumed cluster render past the window too."""
    local = render(scene, "learned", spp=SPP, seed=3, pass_size=5)
    res = render_distributed(scene, "learned", client, spp=SPP, seed=3, pass_size=PASS)
    _same(res, local)
    m = res.metadata
    assert m["cluster_processes_used"] == 2 and m["learned_window_seconds"] > 0
    assert m["shadow_rays"] == local.metadata["shadow_rays"]
    assert m["shadow_rays_blocked"] == local.metadata["shadow_rays_blocked"]
    # A local render stopped past the window, resumed on the cluster.
    calls = []
    part = render(scene, "learned", spp=SPP, seed=3, pass_size=4,
                  should_stop=lambda: calls.append(1) or len(calls) >= 3)
    assert part.partial and part.metadata["spp"] == 12
    resumed = render_distributed(scene, "learned", client, spp=SPP, seed=3, pass_size=PASS,
                                 accumulator=part.accumulator, start_sample=12)
    _same(resumed, local)


def test_workers_have_own_pocl_cache_and_thread_cap(scene, client):
    from manylights.renderer.distributed import warm_up
    info = warm_up(client, scene, "uniform")
    dirs = {i["pocl_cache_dir"] for i in info}
    assert len(info) == 2 and len(dirs) == 2 and None not in dirs
    assert all(i["pocl_threads"] == "1" for i in info)


def test_device_is_honoured_on_workers(scene, client):
    with pytest.raises(ManylightsError, match="no OpenCL device matches"):
        render_distributed(scene, "uniform", client, spp=2, seed=7, pass_size=1,
                           device="no-such-device", retries=0)
    res = render_distributed(scene, "uniform", client, spp=2, seed=7, pass_size=1,
                             device="portable")
    assert "Portable Computing Language" in res.metadata["device"]


def test_worker_killed_mid_render(scene, client):
    """After the first pass is merged, a worker process that has passes assigned or holds
    finished ones dies (os._exit): those passes are computed again on the other worker (or the
    one the nanny restarts), and the image is still bit for bit the single-process one."""
    spp, k = 192, 24  # passes of about 0.1 s, so some are running when the worker dies
    reference = render(scene, "uniform", spp=spp, seed=11, pass_size=50)
    killed = {}
    merged = []
    pids = client.run(os.getpid)

    def on_pass(info):
        merged.append(info)
        if killed:
            return
        workers = client.scheduler_info()["workers"]
        busy = client.processing()
        held = client.has_what()
        victim = max(workers, key=lambda a: len(busy.get(a, ())) + len(held.get(a, ())))
        keys = [str(x) for x in (*busy.get(victim, ()), *held.get(victim, ()))]
        passes = {int(re.search(r"-pass(\d+)-", x).group(1)) for x in keys if "-pass" in x}
        killed.update(address=victim, pid=pids[victim], passes=passes)
        client.run(os._exit, 1, workers=[victim], on_error="ignore")

    res = render_distributed(scene, "uniform", client, spp=spp, seed=11, pass_size=k,
                             on_pass=on_pass)
    _same(res, reference)
    assert res.metadata["spp"] == spp and not res.partial
    lost = killed["passes"] - {merged[0]["index"]}
    assert lost, "the killed worker had no pass: the test tested nothing"
    by_index = {m["index"]: m for m in merged}
    for i in lost:  # every pass the dead worker had was rendered by another process
        assert by_index[i]["pid"] != killed["pid"]
    # The nanny brings the worker back; later renders have two workers again.
    client.wait_for_workers(2, timeout=60)


def test_stop_gives_partial_prefix_and_resumes(scene, client):
    calls = []

    def stop():
        calls.append(1)
        return len(calls) >= 2

    res = render_distributed(scene, "uniform", client, spp=SPP, seed=7, pass_size=PASS,
                             should_stop=stop, in_flight=2)
    assert res.partial and 0 < res.metadata["spp"] < SPP
    ref = render(scene, "uniform", spp=res.metadata["spp"], seed=7)
    _same(res, ref)
    # Resumed from its accumulators, on the cluster: the uninterrupted render, bit for bit.
    full = render_distributed(scene, "uniform", client, spp=SPP, seed=7, pass_size=PASS,
                              accumulator=res.accumulator, start_sample=res.metadata["spp"])
    _same(full, render(scene, "uniform", spp=SPP, seed=7))
    assert full.metadata["resumed_at"] == res.metadata["spp"] and not full.partial


def test_cli_cluster_address(tmp_path, client):
    """`--cluster tcp://...`: the command line on a running scheduler (the fixture's)."""
    import json
    from manylights.cli import main
    out = tmp_path / "c.exr"
    address = client.scheduler_info()["address"]
    rc = main(["render", str(SCENE), "--cluster", address, "--spp", "2", "--pass-size", "1",
               "-o", str(out), "--quiet"])
    assert rc == 0 and out.exists()
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["spp"] == 2 and meta["cluster"] == address and meta["passes"] == 2
    assert main(["render", str(SCENE), "--cluster", "local:0", "-o", str(out), "--quiet"]) == 2
