"""The scene generator's light size options: a fixed side, or a fixed total light area (the
side shrinking as 1/sqrt(N)), with the total power the same whatever N; its two layouts (the
volume of before, bit for bit, and a thin layer under a ceiling)."""

import hashlib
import math

import numpy as np
import pytest

from manylights.renderer.records import camera_record, light_power
from manylights.accel.bvh import intersect_brute
from manylights.cli import main as cli_main
from manylights.errors import ManylightsError
from manylights.scene.generate import (CEILING_GAP, CEILING_HEIGHT, CEILING_LAYER, CEILING_TILT,
                                 ManyLightsSpec, many_lights_xml)
from manylights.scene.mitsuba_xml import parse_scene_string


def lights_of(spec):
    return parse_scene_string(many_lights_xml(spec), path="<generated>").lights


@pytest.mark.parametrize("n", [10, 1000])
def test_total_light_area_is_kept(n):
    spec = ManyLightsSpec(lights=n, total_light_area=2.5, width=8, height=6)
    assert spec.side == pytest.approx(math.sqrt(2.5 / n))
    lights = lights_of(spec)
    assert len(lights) == n
    np.testing.assert_allclose(lights.area, spec.side**2, rtol=1e-6)
    assert lights.area.sum() == pytest.approx(2.5, rel=1e-6)


def test_total_power_does_not_depend_on_size_or_count():
    """The same at one N whatever the size (the radiance scales as 1/side^2); across N equal
    but for the random tints' mean luminance."""
    def total(n, **kw):
        return light_power(lights_of(ManyLightsSpec(lights=n, width=8, height=6, **kw))).sum()

    for n in (10, 1000):
        fixed = total(n)
        assert total(n, total_light_area=2.5) == pytest.approx(fixed, rel=1e-5)
        assert total(n, total_light_area=0.1) == pytest.approx(fixed, rel=1e-5)
    assert total(1000) == pytest.approx(total(10), rel=0.05)


def test_fixed_side_by_default():
    spec = ManyLightsSpec(lights=50, light_size=0.1, width=8, height=6)
    assert spec.side == 0.1
    np.testing.assert_allclose(lights_of(spec).area, 0.01, rtol=1e-6)


@pytest.mark.parametrize("area", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_total_area_is_refused(area):
    with pytest.raises(ManylightsError, match="total light area"):
        ManyLightsSpec(lights=10, total_light_area=area).validate()


def test_side_too_large_is_refused():
    with pytest.raises(ManylightsError, match="light size"):
        ManyLightsSpec(lights=1, total_light_area=100.0).validate()


# The layouts. sha256 of the default (volume) layout's XML, computed before the layout option
# existed: the option must leave today's scenes bit for bit as they were.
VOLUME_XML_SHA256 = {
    (("lights", 20), ("width", 8), ("height", 6)):
        "74de40cd5dded615570d062bc0f4f0a15043891f37097abfdc3444c13ed4caf7",
    (("lights", 7), ("occluded", 0.5), ("seed", 3), ("decades", 2.0), ("width", 8), ("height", 6)):
        "7e308f8aa7ba48c50f48a788fd0a3f11c5115e724d76a6eea5407fe4604bc5b9",
    (("lights", 30), ("total_light_area", 2.5), ("seed", 1), ("width", 8), ("height", 6)):
        "c2280efb7b42ec1a95a027da1002d11770e67c54c0e53f69548b6d5818d66422",
}


@pytest.mark.parametrize("kw", list(VOLUME_XML_SHA256))
def test_volume_layout_is_the_scene_of_before(kw):
    spec = ManyLightsSpec(**dict(kw))
    assert spec.layout == "volume"
    for s in (spec, ManyLightsSpec(**dict(kw), layout="volume")):
        assert hashlib.sha256(many_lights_xml(s).encode()).hexdigest() == VOLUME_XML_SHA256[kw]


def _ceiling(n=200, **kw):
    return ManyLightsSpec(lights=n, layout="ceiling", width=8, height=6, **kw)


@pytest.mark.parametrize("kw", [{}, {"total_light_area": 2.5}, {"occluded": 0.3}])
def test_ceiling_lights_are_in_a_thin_layer_under_the_ceiling_facing_down(kw):
    spec = _ceiling(**kw)
    scene = parse_scene_string(many_lights_xml(spec), path="<generated>")
    lights = scene.lights
    assert len(lights) == spec.lights
    centres = lights.p + (lights.e1 + lights.e2) / 2
    lo, hi = spec.light_heights()
    assert hi - lo == pytest.approx(CEILING_LAYER)
    assert np.all((centres[:, 1] >= lo - 1e-6) & (centres[:, 1] <= hi + 1e-6))
    assert np.all(np.abs(centres[:, [0, 2]]) <= spec.extent)
    down = -lights.normal[:, 1]
    assert np.all(down >= math.cos(math.radians(CEILING_TILT)) - 1e-6)
    assert down.min() < math.cos(math.radians(CEILING_TILT / 2))  # tilted, not all flat
    # Nothing but the ceiling itself reaches the ceiling (lights' corners, enclosing boxes).
    y = scene.triangles[..., 1]
    at_ceiling = np.all(np.abs(y - CEILING_HEIGHT) < 1e-9, axis=1)
    assert at_ceiling.sum() == 2 and np.all(scene.tri_light[at_ceiling] == -1)
    assert y[~at_ceiling].max() < CEILING_HEIGHT - CEILING_GAP / 2


def test_layouts_share_the_lights_but_for_height_and_tilt():
    vol = lights_of(ManyLightsSpec(lights=100, occluded=0.2, width=8, height=6))
    ceil = lights_of(_ceiling(100, occluded=0.2))
    cv, cc = (x.p + (x.e1 + x.e2) / 2 for x in (vol, ceil))
    np.testing.assert_allclose(cc[:, [0, 2]], cv[:, [0, 2]], atol=1e-6)
    np.testing.assert_array_equal(ceil.emission, vol.emission)
    assert cv[:, 1].min() < 1.0 and cc[:, 1].min() > 2.5


def test_ceiling_camera_is_under_the_layer_and_sees_only_floor_and_boxes():
    scene = parse_scene_string(many_lights_xml(_ceiling(50)), path="<generated>")
    cam = camera_record(scene.sensor)[0]
    assert cam["origin"][1] < _ceiling(50).light_heights()[0]
    # Rays through the film's corners, edge midpoints and centre.
    sx, sy = (g.ravel() for g in np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]))
    d = (cam["forward"] + sx[:, None] * cam["tan_x"] * cam["right"]
         + sy[:, None] * cam["tan_y"] * cam["up"]).astype(np.float64)
    t, tri = intersect_brute(scene.triangles, np.broadcast_to(cam["origin"], d.shape), d)
    assert np.all(np.isfinite(t))
    assert np.all(scene.tri_light[tri] == -1)
    assert np.all(scene.triangles[tri][..., 1].max(axis=1) <= 1.0)  # the floor or a box


def test_ceiling_refuses_lights_that_do_not_fit():
    assert _ceiling(25_000).validate()     # side 0.05: 62.5 under the ceiling's 8 x 8
    with pytest.raises(ManylightsError, match="do not fit under the ceiling"):
        _ceiling(26_000).validate()
    assert _ceiling(100_000, total_light_area=2.5).validate().side == pytest.approx(0.005)


def test_bad_layout_is_refused():
    with pytest.raises(ManylightsError, match="layout must be one of volume, ceiling"):
        ManyLightsSpec(lights=10, layout="attic").validate()


def test_generate_command_writes_the_layout(tmp_path):
    out = tmp_path / "hall.xml"
    assert cli_main(["generate", "-n", "30", "--layout", "ceiling", "--total-light-area", "1",
                     "--width", "8", "--height", "6", "-o", str(out)]) == 0
    assert out.read_text() == many_lights_xml(_ceiling(30, total_light_area=1.0))


# The rooms layout (manylights.scene.rooms, tested in test_rooms.py) through the command.

def test_generate_command_writes_the_rooms_layout(tmp_path):
    from manylights.scene.rooms import RoomsSpec, rooms_xml
    out = tmp_path / "floor.xml"
    assert cli_main(["generate", "--layout", "rooms", "--rooms", "3", "--room-grid", "2",
                     "--door-width", "1.2", "--door-height", "2.0", "--seed", "5",
                     "-o", str(out)]) == 0
    spec = RoomsSpec(rooms=3, grid=2, door_width=1.2, door_height=2.0, seed=5)
    assert out.read_text() == rooms_xml(spec)
    scene = parse_scene_string(out.read_text(), path=str(out))
    assert len(scene.lights) == 36 and scene.sensor.width == 256


def test_generate_defaults_are_those_of_before():
    """The flags' defaults moved into the specs; the volume scene must not have changed."""
    from manylights.cli import build_parser
    args = build_parser().parse_args(["generate", "-o", "x.xml"])
    from manylights.scene.generate import generated_xml
    assert generated_xml(args) == many_lights_xml(ManyLightsSpec())


@pytest.mark.parametrize("argv, message", [
    (["--layout", "rooms", "-n", "100"], "--lights does not apply to --layout rooms"),
    (["--layout", "rooms", "--occluded", "0.1"], "--occluded does not apply"),
    (["--layout", "rooms", "--decades", "2"], "--decades does not apply"),
    (["--rooms", "4"], "--rooms does not apply to --layout volume"),
    (["--layout", "ceiling", "--door-width", "1"], "--door-width does not apply"),
    (["--layout", "rooms", "--rooms", "1"], "rooms must be in 2..100"),
])
def test_flags_of_another_layout_are_refused(tmp_path, capsys, argv, message):
    out = tmp_path / "x.xml"
    assert cli_main(["generate", *argv, "-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
