"""The viewer's parts that need no device: painting follows the region maps' pixel-centre
convention, the plan file and mask it writes load back as the same plan, binary messages
round-trip, and the camera's orbit, pan, zoom and saved lookat do what they say."""

from __future__ import annotations

import math

import numpy as np
import pytest

from manylights.errors import ManylightsError
from manylights.renderer.options import RenderOptions
from manylights.scene import transform as tf
from manylights.scene.mitsuba_xml import load_scene
from manylights.selective.maps import Rect, ShapesMap, shapes_map
from manylights.selective.plan_file import load_plan
from manylights.view import protocol
from manylights.view.camera import Camera, scene_with_camera
from manylights.view.export import check_name, plan_toml, write_mask
from manylights.view.regions import (RegionSettings, options_from, paint_rect, paint_stroke,
                                     plan_of)


@pytest.mark.parametrize("corners", [(3.2, 2.0, 18.0, 14.6), (18.0, 14.6, 3.2, 2.0),
                                     (-5, -5, 0.4, 100), (0.5, 0.5, 1.5, 1.49)])
def test_a_painted_rectangle_is_the_region_maps_rectangle(corners):
    ids = np.zeros((30, 40), np.uint8)
    x0, y0, x1, y1 = corners
    x0, x1 = sorted((x0, x1))
    y0, y1 = sorted((y0, y1))
    want = shapes_map(ShapesMap((Rect(x0, y0, x1, y1, 3),), 0, "pixels"), 40, 30)
    got = paint_rect(ids, 3, *corners)
    assert np.array_equal(got, want)
    assert not ids.any()   # painting returns a copy


def test_a_stroke_paints_the_pixels_within_its_radius():
    ids = np.zeros((20, 30), np.uint8)
    out = paint_stroke(ids, 2, [[5, 10], [25, 10]], 2.0)
    y, x = np.mgrid[0:20, 0:30] + 0.5
    # Distance from each pixel centre to the segment (5, 10)-(25, 10).
    d = np.hypot(x - np.clip(x, 5, 25), y - 10)
    assert np.array_equal(out == 2, d <= 2.0)
    dot = paint_stroke(ids, 1, [[0.5, 0.5]], 0.5)
    assert dot.sum() == 1 and dot[0, 0] == 1
    assert not paint_stroke(ids, 1, [[-50, -50], [-40, -40]], 3).any()   # off the image
    for bad in ([], [[1]], [[1, float("nan")]], "x"):
        with pytest.raises(ManylightsError):
            paint_stroke(ids, 1, bad, 2)
    with pytest.raises(ManylightsError):
        paint_stroke(ids, 1, [[1, 1]], 0)


def test_options_from_the_page_are_checked_for_type_and_value():
    base = RenderOptions("uniform")
    assert options_from({"estimator": "ris", "candidates": 4}, base) == RenderOptions(
        "ris", candidates=4)
    assert options_from({"integrator": None, "max_depth": None}, base) == base
    for bad in ({"estimator": 3}, {"shadow_rays": "2"}, {"mis": 1}, {"max_depth": 1.5},
                {"shadow_rays": 0}, {"estimator": "nope"}, {"colour": 1}, {"mis": None}, []):
        with pytest.raises(ManylightsError):
            options_from(bad, base)


def test_the_plan_file_and_mask_load_back_as_the_same_plan(tmp_path):
    ids = np.zeros((30, 40), np.uint8)
    ids = paint_rect(ids, 1, 2, 2, 20, 20)
    ids = paint_stroke(ids, 7, [[30, 5], [35, 25]], 3)
    table = {0: RegionSettings(RenderOptions("uniform"), 4, "background"),
             1: RegionSettings(RenderOptions("ris", candidates=4, ris_source="tree",
                                             mis=False), 16, 'a "quoted" name'),
             7: RegionSettings(RenderOptions("tree", integrator="path", max_depth=3,
                                             shadow_rays=2), 2, "")}
    write_mask(tmp_path / "p-mask.png", ids)
    (tmp_path / "p.toml").write_text(plan_toml(table, "p-mask.png", ["a comment"]))
    plan = load_plan(tmp_path / "p.toml")
    want = plan_of(ids, table)
    assert plan.regions == want.regions
    assert np.array_equal(plan.region_map(40, 30), ids)
    for rid, s in table.items():
        assert plan.regions[rid].options() == s.options and plan.regions[rid].spp == s.spp


def test_export_names_name_no_folder():
    assert check_name("view-2.b") == "view-2.b"
    for bad in ("../x", "a/b", "", ".hidden", "a..b", "x" * 65, 3):
        with pytest.raises(ManylightsError):
            check_name(bad)


def test_binary_messages_round_trip():
    a = np.arange(12, dtype=np.float32) * 0.5
    u = np.array([0, 1, 255], np.uint8)
    msg = protocol.encode({"type": "frame", "n": 3}, {"rgb": (a.tobytes(), "f32"),
                                                      "ids": (u.tobytes(), "u8"),
                                                      "more": (a[:5].tobytes(), "f32")})
    header, layers = protocol.decode(msg)
    assert header["type"] == "frame" and header["n"] == 3
    assert np.array_equal(layers["rgb"], a) and np.array_equal(layers["ids"], u)
    assert np.array_equal(layers["more"], a[:5])
    assert all(off % 4 == 0 for off, _, _ in header["layers"].values())
    head = int.from_bytes(msg[:4], "little")
    assert head > 0 and head % 4 == 0


def _camera():
    return Camera((0.0, 1.0, 3.85), (0.0, 1.0, 0.0), (0.0, 1.0, 0.0))


def test_orbit_keeps_the_distance_and_pitch_raises_the_eye():
    c = _camera()
    o = c.orbit(0.5, 0.0)
    assert math.dist(o.origin, o.target) == pytest.approx(3.85)
    assert o.origin[1] == pytest.approx(1.0) and o.origin[0] != pytest.approx(0.0)
    up = c.orbit(0.0, 0.3)
    assert up.origin[1] > 1.0 and math.dist(up.origin, up.target) == pytest.approx(3.85)
    # The angle to the up axis changed by the pitch.
    back = np.subtract(up.origin, up.target) / 3.85
    assert math.asin(back[1]) == pytest.approx(0.3)
    top = c.orbit(0.0, 10.0)   # stops short of the pole, where the lookat would fail
    tf.lookat(top.origin, top.target, top.up)
    assert o.moved and not c.moved


def test_pan_moves_eye_and_target_together_and_zoom_moves_the_eye():
    c = _camera()
    p = c.pan(0.1, 0.0, math.tan(math.radians(39.3 / 2)))
    shift = np.subtract(p.origin, c.origin)
    assert np.allclose(shift, np.subtract(p.target, c.target))
    # Dragging right moves the scene right: the eye moves to the image's left (-x here,
    # looking down -z with +y up).
    assert shift[0] < 0 and shift[1] == pytest.approx(0) and shift[2] == pytest.approx(0)
    z = c.zoom(0.5)
    assert math.dist(z.origin, z.target) == pytest.approx(3.85 / 2) and z.target == c.target


def test_the_saved_view_parses_to_the_cameras_matrix(tmp_path):
    from view_helpers import CORNELL
    cam = Camera.of_scene(load_scene(CORNELL)).orbit(0.3, -0.2).pan(0.1, 0.05, 0.35).zoom(0.7)
    text = scene_with_camera(CORNELL.read_text(), cam)
    path = tmp_path / "view.xml"
    path.write_text(text)
    scene = load_scene(path)
    assert np.array_equal(scene.sensor.to_world, tf.lookat(cam.origin, cam.target, cam.up))
    assert np.array_equal(scene.sensor.to_world, cam.to_world(np.eye(4)))
    # A sensor without a to_world gets one.
    bare = '<scene version="3.0.0"><sensor type="perspective"><float name="fov" value="40"/>' \
           '</sensor></scene>'
    assert cam.lookat_xml() in scene_with_camera(bare, cam)
    with pytest.raises(ManylightsError):
        scene_with_camera("<scene/>", cam)


def test_the_scenes_camera_is_kept_exactly_until_it_moves():
    from view_helpers import CORNELL
    scene = load_scene(CORNELL)
    cam = Camera.of_scene(scene)
    assert np.array_equal(cam.sensor(scene.sensor).to_world, scene.sensor.to_world)
    assert cam.target == pytest.approx((0.0, 1.0, 0.0))   # the box's centre on the axis
