"""The viewer's server without a browser: a Python client over its WebSocket receives frames,
switches the estimator, paints, moves the camera and exports; what it exports renders
through `manylights render --regions` to the viewer's pixels; requests without the token,
bad requests and paths outside the scene's folder are refused while the server lives on."""

from __future__ import annotations

import json
import signal
import time

import aiohttp
import numpy as np
import pytest

import manylights
from manylights.renderer.output import read_exr
from manylights.selective.plan_file import load_plan
from manylights.view.client import RequestError, ViewerClient

from conftest import run


def cli(argv) -> int:
    """`manylights ARGV` in this process (its signal handlers put back after)."""
    from manylights.cli import main
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return main(argv)
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)


def rgb_of(client) -> np.ndarray:
    st = client.state
    return np.asarray(client.layers["rgb"]).reshape(st["height"], st["width"], 3)


def test_a_request_without_the_token_is_refused(viewer):
    v = viewer()
    base = f"http://127.0.0.1:{v.port}"

    async def go():
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as http:
            for path in ("/", "/ws", "/?token=wrong", "/files/small.xml", "/nothing"):
                async with http.get(base + path) as r:
                    assert r.status == 403, path
            with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                await http.ws_connect(f"ws://127.0.0.1:{v.port}/ws?token=wrong")
            assert e.value.status == 403
            with pytest.raises(aiohttp.WSServerHandshakeError) as e:   # another site's page
                await http.ws_connect(f"ws://127.0.0.1:{v.port}/ws?token={v.token}",
                                      headers={"Origin": "http://elsewhere.example"})
            assert e.value.status == 403
            async with http.get(v.url) as r:
                assert r.status == 200 and "manylights view" in await r.text()
                assert "http://" not in (await r.text()).split("<script>", 1)[1].split(
                    "</script>")[0].replace("http://127.0.0.1", "")   # no outside fetch
            async with http.get(base + "/") as r:   # the cookie carries the token now
                assert r.status == 200
            # With the token, still nothing but the session's own exports is served.
            for path in ("/files/small.xml", "/files/..%2Fsmall.xml", "/files/%2Fetc%2Fpasswd",
                         "/../../etc/passwd", "/static/index.html", "/setup.cfg"):
                async with http.get(base + path) as r:
                    assert r.status == 404, path
    run(go())
    assert v.session.frames == 0   # no page was connected: nothing rendered


def test_frames_stream_in_and_switching_the_estimator_restarts(viewer, scene_file,
                                                              monkeypatch):
    from manylights.renderer import passes
    built = []
    real = passes.Renderer.__init__

    def counting(self, scene, options="uniform", *a, **kw):
        built.append(options.estimator)
        real(self, scene, options, *a, **kw)
    monkeypatch.setattr(passes.Renderer, "__init__", counting)
    v = viewer("uniform", spp=6)

    async def go():
        async with ViewerClient(v.url) as c:
            assert c.state["regions"]["0"]["options"]["estimator"] == "uniform"
            done = await c.frame(lambda h: h["converged"])
            first = c.frames[0]
            assert first["run"] == 1 and first["spp_max"] < 6 and len(c.frames) >= 2
            assert done["spp_min"] == done["spp_max"] == 6 and done["samples_per_second"] > 0
            assert all(np.isfinite(h["est_relmse"]) for h in c.frames)
            uniform = rgb_of(c).copy()
            n = len(c.frames)
            ack = await c.request({"type": "region", "id": 0, "options": {"estimator": "power"}})
            new = await c.frame(lambda h: h["version"] == ack["version"], after=n)
            assert new["run"] == 2 and new["label"] == "power" and new["spp_max"] < 6
            last = await c.frame(lambda h: h["converged"] and h["run"] == 2, after=n)
            assert c.frames[-1] is last
            assert c.state["regions"]["0"]["options"]["estimator"] == "power"
            power = rgb_of(c).copy()
            # Back to uniform: its Renderer is kept, so nothing is built again.
            ack = await c.request({"type": "region", "id": 0,
                                   "options": {"estimator": "uniform"}})
            await c.frame(lambda h: h["converged"] and h["version"] == ack["version"])
            assert np.array_equal(rgb_of(c), uniform)
            return uniform, power
    uniform, power = run(go())
    assert built == ["uniform", "power"]
    monkeypatch.undo()
    for est, img in (("uniform", uniform), ("power", power)):
        ref = manylights.render(scene_file, est, spp=6, seed=0)
        assert np.array_equal(img, ref.rgb.astype(np.float32)), est


def test_a_painted_plan_exports_and_renders_the_same_pixels_through_the_cli(viewer, scene_file,
                                                                          tmp_path):
    v = viewer("uniform", spp=4)

    async def go():
        async with ViewerClient(v.url) as c:
            await c.request({"type": "region", "id": 1, "options": {"estimator": "tree"},
                             "spp": 6, "name": "rect"})
            await c.request({"type": "paint", "id": 1, "shape": "rect",
                             "x0": 3.2, "y0": 2, "x1": 18, "y1": 14.6})
            await c.request({"type": "region", "id": 2, "spp": 3, "options": {
                "estimator": "power", "integrator": "path", "max_depth": 3}})
            ack = await c.request({"type": "paint", "id": 2, "shape": "stroke", "radius": 3,
                                   "points": [[24, 18], [34, 24]]})
            await c.frame(lambda h: h["converged"] and h["version"] == ack["version"])
            await c.wait(lambda: c.ids is not None and set(np.unique(c.ids)) == {0, 1, 2})
            answer = await c.request({"type": "export", "name": "painted"})
            assert answer["converged"] and answer["version"] == ack["version"]
            async with aiohttp.ClientSession() as http:
                url = f"http://127.0.0.1:{v.port}/files/painted.toml?token={v.token}"
                async with http.get(url) as r:
                    assert r.status == 200
                    served = await r.read()
            return answer["files"], np.array(c.ids), served
    files, ids, served = run(go())
    folder = scene_file.parent
    assert {k: p.rsplit("/", 1)[-1] for k, p in files.items()} == {
        "plan": "painted.toml", "mask": "painted-mask.png", "exr": "painted.exr"}
    assert all(str(folder) in p for p in files.values())
    assert served == (folder / "painted.toml").read_bytes()
    plan = load_plan(files["plan"])
    assert {rid: (r.estimator, r.spp) for rid, r in plan.regions.items()} == {
        0: ("uniform", 4), 1: ("tree", 6), 2: ("power", 3)}
    assert plan.regions[2].integrator == "path" and plan.regions[2].max_depth == 3
    assert np.array_equal(plan.region_map(40, 30).ravel(), ids)
    out = tmp_path / "cli.exr"
    assert cli(["render", str(scene_file), "--regions", files["plan"], "--seed", "0",
                "-o", str(out), "--no-png", "-q"]) == 0
    mine, _ = read_exr(files["exr"])
    theirs, _ = read_exr(out)
    assert set(theirs) <= set(mine)
    for name in theirs:
        assert np.array_equal(mine[name], theirs[name]), name
    assert np.array_equal(theirs["samples"][ids.reshape(30, 40) == 1], np.full((ids == 1).sum(), 6))


def test_bad_requests_get_an_error_and_the_server_lives(viewer):
    v = viewer("uniform", spp=3)
    bad = [
        "not json", "[1, 2]", json.dumps({"no": "type"}),
        {"type": "nope"},
        {"type": "region", "id": 0, "spp": 0},
        {"type": "region", "id": 0, "spp": "lots"},
        {"type": "region", "id": 0, "options": {"estimator": "magic"}},
        {"type": "region", "id": 0, "options": {"shadow_rays": "many"}},
        {"type": "region", "id": 0, "options": {"colour": 1}},
        {"type": "region", "id": 1000},
        {"type": "paint", "id": 1, "shape": "blob"},
        {"type": "paint", "id": 1, "shape": "stroke", "points": [[0, "a"]], "radius": 2},
        {"type": "paint", "id": 1, "shape": "rect", "x0": 0, "y0": 0, "x1": 1e400, "y1": 1},
        {"type": "delete_region", "id": 0},
        {"type": "camera", "action": "zoom", "factor": 0},
        {"type": "camera", "action": "spin"},
        {"type": "export", "name": "../outside"},
        {"type": "pause"},
        {"type": "layers", "layers": ["secrets"]},
    ]

    async def go():
        async with ViewerClient(v.url) as c:
            await c.frame(lambda h: h["converged"])
            for msg in bad:
                before = len(c.errors)
                if isinstance(msg, str):
                    await c.ws.send_str(msg)
                    await c.wait(lambda n=before: len(c.errors) > n)
                else:
                    with pytest.raises(RequestError) as e:
                        await c.request(msg)
                    assert e.value.args[0], msg
            before = len(c.errors)
            await c.ws.send_bytes(b"\x00\x01")
            await c.wait(lambda: len(c.errors) > before)
            assert all(m["message"] for m in c.errors)
            # Nothing changed, and the server still renders.
            assert c.state["version"] == 0
            assert c.state["regions"]["0"]["options"]["estimator"] == "uniform"
            n = len(c.frames)
            ack = await c.request({"type": "region", "id": 0, "spp": 5})
            await c.frame(lambda h: h["converged"] and h["version"] == ack["version"], after=n)
            return c.errors
    errors = run(go())
    text = " ".join(m["message"] for m in errors)
    for word in ("JSON", "unknown request type 'nope'", "spp", "magic", "region id", "blob",
                 "zoom", "export name"):
        assert word in text, word


def test_closing_the_page_stops_rendering_and_a_new_page_resumes(viewer):
    v = viewer("uniform", spp=1 << 20)   # far more than the test waits for

    async def watch(frames):
        async with ViewerClient(v.url) as c:
            await c.frame(lambda h: h["number"] >= frames)
    run(watch(2))
    end = time.monotonic() + 10
    while v.session.status()["status"] != "idle":
        assert time.monotonic() < end, v.session.status()
        time.sleep(0.02)
    n = v.session.frames
    time.sleep(0.4)
    assert v.session.frames == n
    run(watch(n + 2))   # frames go on from where they stopped
    assert v.session.latest.header["run"] == 1


def test_the_camera_moves_and_the_view_is_saved_as_the_scenes_lookat(viewer, scene_file):
    v = viewer("tree", spp=3)

    async def go():
        async with ViewerClient(v.url) as c:
            await c.frame(lambda h: h["converged"])
            await c.request({"type": "camera", "action": "orbit", "yaw": 0.4, "pitch": 0.15})
            await c.request({"type": "camera", "action": "pan", "dx": 0.05, "dy": -0.02})
            ack = await c.request({"type": "camera", "action": "zoom", "factor": 0.9})
            last = await c.frame(lambda h: h["converged"] and h["version"] == ack["version"])
            assert last["label"] == "camera" and c.state["camera"]["moved"]
            saved = await c.request({"type": "save_view"})
            return saved, rgb_of(c).copy()
    saved, img = run(go())
    path = scene_file.with_name("small-view.xml")
    assert saved["path"] == str(path) and saved["xml"] in path.read_text()
    ref = manylights.render(path, "tree", spp=3, seed=0)
    assert np.array_equal(img, ref.rgb.astype(np.float32))
    assert not np.array_equal(img, manylights.render(scene_file, "tree", spp=3).rgb.astype(
        np.float32))
    # Only the sensor's transform changed.
    old, new = scene_file.read_text(), path.read_text()
    assert old.split("<transform", 1)[0] == new.split("<transform", 1)[0]
    assert old.split("</sensor>", 1)[1] == new.split("</sensor>", 1)[1]


def test_relmse_against_a_reference_and_the_layers_a_page_asks_for(viewer, scene_file,
                                                                   tmp_path):
    ref_path = tmp_path / "ref.exr"
    reference = manylights.render(scene_file, "tree", spp=32, seed=7)
    reference.write(ref_path)
    v = viewer("uniform", spp=8, reference=str(ref_path))

    async def go():
        async with ViewerClient(v.url) as c:
            assert c.state["reference"] == str(ref_path)
            await c.frame(lambda h: h["converged"])
            assert set(c.layers) == {"rgb"}
            errors = [h["relmse"] for h in c.frames]
            n = len(c.frames)
            await c.request({"type": "layers", "layers": ["variance", "spp"]})
            await c.frame(after=n)   # the latest frame again, with them
            return errors, {k: np.array(a) for k, a in c.layers.items()}
    errors, layers = run(go())
    assert all(e is not None and e > 0 for e in errors) and errors[-1] < errors[0]
    ref = read_exr(ref_path)[0]
    ref = np.stack([ref[c] for c in "RGB"], -1).astype(np.float64)
    final = v.session.latest
    assert errors[-1] == pytest.approx(float(np.mean((final.mean - ref) ** 2 / (ref ** 2 + 1e-2))))
    assert set(layers) == {"rgb", "variance", "spp"}
    assert np.array_equal(layers["spp"], np.full(40 * 30, 8, np.float32))
    from manylights.selective.maps import relative_variance
    assert np.array_equal(layers["variance"], relative_variance(
        final.mean, final.variance).astype(np.float32).ravel())


def test_exports_outside_the_scenes_folder_are_written_but_not_served(viewer, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    v = viewer("uniform", spp=1, out_dir=str(elsewhere))

    async def go():
        async with ViewerClient(v.url) as c:
            await c.frame(lambda h: h["converged"])
            files = (await c.request({"type": "export", "name": "out"}))["files"]
            async with aiohttp.ClientSession() as http:
                url = f"http://127.0.0.1:{v.port}/files/out.toml?token={v.token}"
                async with http.get(url) as r:
                    return files, r.status
    files, status = run(go())
    assert status == 404
    assert all(p.startswith(str(elsewhere)) for p in files.values())
    assert (elsewhere / "out.toml").is_file() and (elsewhere / "out.exr").is_file()


def test_an_error_while_rendering_is_shown_and_the_server_lives(viewer):
    v = viewer("uniform", spp=2, device="no such device")

    async def go():
        async with ViewerClient(v.url) as c:
            await c.wait(lambda: c.status and c.status["status"] == "error")
            # Requests are still answered (the settings change; rendering cannot start).
            ack = await c.request({"type": "region", "id": 0, "spp": 3})
            return c.status["message"], ack
    message, ack = run(go())
    assert "no such device" in message and ack["version"] == 1


def test_a_render_that_fails_is_reported_and_the_next_change_renders(viewer, monkeypatch):
    from manylights.errors import ManylightsError
    from manylights.view.progressive import ProgressiveImage
    real = ProgressiveImage.renderer

    def renderer(self, options):
        if options.estimator == "power":
            raise ManylightsError("the device ran out of memory building power")
        if options.estimator == "tree":
            raise RuntimeError("a bug")
        return real(self, options)
    monkeypatch.setattr(ProgressiveImage, "renderer", renderer)
    v = viewer("uniform", spp=2)

    async def go():
        async with ViewerClient(v.url) as c:
            await c.frame(lambda h: h["converged"])
            seen = []
            for est in ("power", "tree"):
                await c.request({"type": "region", "id": 0, "options": {"estimator": est}})
                await c.wait(lambda: c.status["status"] == "error")
                seen.append(c.status["message"])
                n = len(c.frames)
                ack = await c.request({"type": "region", "id": 0,
                                       "options": {"estimator": "uniform"}})
                await c.frame(lambda h: h["converged"] and h["version"] == ack["version"],
                              after=n)
            return seen
    power, tree = run(go())
    assert "out of memory" in power and "RuntimeError: a bug" in tree
