"""The viewer's image without a server: frames stopped between passes, repainted regions and
a moved camera leave every pixel bit for bit the pixel of a full render with its region's
options at its sample count."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import manylights
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene
from manylights.view.camera import Camera
from manylights.view.progressive import ProgressiveImage, Target
from manylights.view.regions import RegionSettings, paint_rect

SEED = 3


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from view_helpers import small_scene
    return manylights.load(small_scene(tmp_path_factory.mktemp("scene")))


def full(scene, estimator, spp, seed=SEED, **kw):
    return manylights.render(scene, estimator, spp=spp, seed=seed, **kw)


def test_a_stopped_frame_then_the_rest_equal_full_renders(scene):
    img = ProgressiveImage(DeviceScene(scene))
    ids = np.zeros((scene.sensor.height, scene.sensor.width), np.uint8)
    t = Target(ids, {0: RegionSettings(RenderOptions("power"), 9)}, SEED, 0)
    assert img.apply(t) == ids.size     # every pixel starts
    passes = []
    out = img.render(img.jobs(t, 4, pass_size=1), should_stop=lambda: passes.append(1) or
                     len(passes) >= 2)
    assert out.partial and len(passes) == 2
    assert (img.next == 2).all()
    mean, var, samples = img.image()
    ref = full(scene, "power", 2)
    assert np.array_equal(mean, ref.rgb) and np.array_equal(var, ref.variance)
    assert np.array_equal(samples, ref.samples)
    while not img.converged(t):
        img.render(img.jobs(t, 3))
    assert np.array_equal(img.image()[0], full(scene, "power", 9).rgb)
    assert img.apply(t) == 0            # nothing changed: nothing restarts


def test_painting_restarts_only_the_painted_pixels(scene):
    img = ProgressiveImage(DeviceScene(scene))
    h, w = scene.sensor.height, scene.sensor.width
    base = RegionSettings(RenderOptions("uniform"), 5)
    t0 = Target(np.zeros((h, w), np.uint8), {0: base}, SEED, 0)
    img.apply(t0)
    img.render(img.jobs(t0, 5))
    ids = paint_rect(t0.ids, 1, 4, 3, 20, 17)
    # Region 1 first has region 0's settings: its pixels keep their samples.
    same = Target(ids, {0: base, 1: base}, SEED, 0)
    assert img.apply(same) == 0
    path = RenderOptions("tree", integrator="path", max_depth=3)
    t1 = Target(ids, {0: replace(base, spp=7), 1: RegionSettings(path, 4)}, SEED, 0)
    assert img.apply(t1) == int((ids == 1).sum()) == 16 * 14
    while not img.converged(t1):
        img.render(img.jobs(t1, 2))
    mean, var, samples = img.image()
    for rid, ref in ((0, full(scene, "uniform", 7)), (1, full(scene, path, 4))):
        m = ids == rid
        assert np.array_equal(mean[m], ref.rgb[m]) and np.array_equal(var[m], ref.variance[m])
        assert np.array_equal(samples[m], ref.samples[m])
    # A lower spp than a pixel has restarts it (its image must be the plan's).
    t2 = Target(ids, {0: replace(base, spp=3), 1: RegionSettings(path, 4)}, SEED, 0)
    assert img.apply(t2) == int((ids == 0).sum())


def test_a_moved_camera_renders_the_moved_scene(scene):
    ds = DeviceScene(scene)
    img = ProgressiveImage(ds)
    sensor0 = scene.sensor
    ids = np.zeros((sensor0.height, sensor0.width), np.uint8)
    t = Target(ids, {0: RegionSettings(RenderOptions("tree"), 3)}, SEED, 0)
    img.apply(t)
    img.render(img.jobs(t, 3))
    cam = Camera.of_scene(scene).orbit(0.3, 0.1).zoom(0.8)
    img.move_camera(cam.sensor(sensor0))
    t = replace(t, generation=1)
    assert img.apply(t) == ids.size
    img.render(img.jobs(t, 3))
    try:
        moved = replace(scene, sensor=cam.sensor(sensor0))
        ref = full(moved, "tree", 3)
        assert np.array_equal(img.image()[0], ref.rgb)
        assert not np.array_equal(ref.rgb, full(replace(scene, sensor=sensor0), "tree", 3).rgb)
    finally:
        scene.sensor = sensor0


def test_a_region_that_learns_is_rendered_whole_as_the_selective_renderer_does(scene):
    from manylights.lights.registry import REGISTRY
    learning = sorted(n for n, e in REGISTRY.items() if e.learns)
    if not learning:
        pytest.skip("no estimator that learns is registered")
    from manylights.selective.plan import Plan, Region
    from manylights.selective.render import render_selective
    ds = DeviceScene(scene)
    img = ProgressiveImage(ds)
    h, w = scene.sensor.height, scene.sensor.width
    table = {0: RegionSettings(RenderOptions("uniform"), 4),
             1: RegionSettings(RenderOptions(learning[0]), 9)}
    first = paint_rect(np.zeros((h, w), np.uint8), 1, 2, 2, 22, 20)
    t = Target(first, table, SEED, 0)
    img.apply(t)
    img.render(img.jobs(t, 4, pass_size=1), should_stop=lambda: True)   # stopped at once
    ids = paint_rect(first, 0, 2, 2, 8, 8)   # the learning region loses some pixels
    t = Target(ids, table, SEED, 0)
    assert img.apply(t) == int((ids == 1).sum()) + int(((first == 1) & (ids == 0)).sum())
    while not img.converged(t):
        img.render(img.jobs(t, 2, pass_size=1),
                   should_stop=lambda: True)   # a stop after every pass
    ref = render_selective(scene, Plan([Region(0, estimator="uniform", spp=4),
                                        Region(1, estimator=learning[0], spp=9)], map=ids),
                           seed=SEED, device_scene=ds)
    mean = img.image()[0]
    assert np.array_equal(mean, ref.mean)
