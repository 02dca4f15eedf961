"""The rooms layout of the scene generator: a floor of R x R rooms joined by doorways, g x g
ceiling lights in each room, the camera looking through a doorway. Its geometry is checked
with rays (doorways open, walls and lintels closed), its lights where and as bright as
promised, its XML byte for byte for a seed, and that Mitsuba 3 reads it too."""

import hashlib
import math

import numpy as np
import pytest

from manylights.accel.bvh import intersect_brute
from manylights.errors import ManylightsError
from manylights.renderer.records import camera_record
from manylights.scene.mitsuba_xml import parse_scene_string
from manylights.scene.rooms import (CEILING_GAP, FRAME_DEPTH, RoomsSpec, furniture_boxes,
                                    rooms_xml)

SMALL = RoomsSpec(rooms=3, grid=3, width=16, height=12)


def scene_of(spec):
    return parse_scene_string(rooms_xml(spec), path="<generated>")


@pytest.fixture(scope="module")
def small():
    return scene_of(SMALL)


def trace(scene, o, d):
    o = np.broadcast_to(np.asarray(o, np.float64), np.shape(d))
    return intersect_brute(scene.triangles, o, np.asarray(d, np.float64))


# sha256 of the XML, for fixed specs: the same seed must give the same file, byte for byte.
XML_SHA256 = {
    (("rooms", 3), ("grid", 3), ("width", 16), ("height", 12)):
        "6a80b671e5ff216978944cd93701083eb7a67bdfd4f5dfa0bc233c0df1750de7",
    (("rooms", 2), ("grid", 5), ("door_width", 1.5), ("door_height", 2.0), ("seed", 7)):
        "ee8ea870038f835cca961672f53824bf232f444a5f259a9a812adc77f4102a2a",
}


@pytest.mark.parametrize("kw", list(XML_SHA256))
def test_same_seed_same_file(kw):
    text = rooms_xml(RoomsSpec(**dict(kw)))
    assert text == rooms_xml(RoomsSpec(**dict(kw)))
    assert hashlib.sha256(text.encode()).hexdigest() == XML_SHA256[kw]


def test_seed_changes_brightness_and_boxes_not_walls():
    a, b = scene_of(SMALL), scene_of(RoomsSpec(**{**SMALL.__dict__, "seed": 1}))
    assert not np.array_equal(a.lights.emission, b.lights.emission)
    np.testing.assert_array_equal(a.lights.p, b.lights.p)        # the grid is fixed
    assert not np.array_equal(a.triangles, b.triangles)          # the furniture moved


def test_lights_are_a_grid_under_every_ceiling_facing_down(small):
    spec, lights = SMALL, small.lights
    assert len(lights) == spec.lights == 81
    np.testing.assert_allclose(lights.normal, np.tile([0.0, -1.0, 0.0], (81, 1)), atol=1e-12)
    np.testing.assert_allclose(lights.area, spec.side ** 2, rtol=1e-9)
    c = lights.p + (lights.e1 + lights.e2) / 2
    np.testing.assert_allclose(c[:, 1], spec.room_height - CEILING_GAP)
    half = spec.side / 2
    per_room = np.zeros((spec.rooms, spec.rooms), int)
    for i in range(spec.rooms):
        for j in range(spec.rooms):
            ox, oz = spec.room_origin(i, j)
            inside = ((c[:, 0] - half > ox) & (c[:, 0] + half < ox + spec.room_size)
                      & (c[:, 2] - half > oz) & (c[:, 2] + half < oz + spec.room_size))
            per_room[i, j] = inside.sum()
    assert np.all(per_room == spec.grid ** 2)


def test_brightness_varies_by_room_over_two_decades_and_by_light_within():
    spec = RoomsSpec(rooms=6, grid=4, width=8, height=6)
    lights = scene_of(spec).lights
    lum = np.log10(lights.emission.mean(axis=1)).reshape(spec.rooms ** 2, spec.grid ** 2)
    room = lum.mean(axis=1)
    within = lum.max(axis=1) - lum.min(axis=1)
    # Rooms: uniform over [-1, 1] decades (36 rooms span most of it); lights within a room:
    # one decade, plus the tint's spread (0.6..1 per channel, at most log10(1 / 0.6)).
    assert 1.5 < room.max() - room.min() < 2.0 + math.log10(1 / 0.6)
    assert np.all(within < 1.0 + math.log10(1 / 0.6)) and np.median(within) > 0.5


def test_mean_room_gets_a_floor_irradiance_of_about_one():
    spec = RoomsSpec(rooms=6, grid=4, width=8, height=6)
    lights = scene_of(spec).lights
    power = math.pi * (lights.area * lights.emission.mean(axis=1)).reshape(36, -1).sum(axis=1)
    scale = power / spec.room_size ** 2   # the room's scale times the mean tint (0.8)
    # The mean of 10^U(-1, 1) is 99 / (20 ln 10) = 2.15; of 10^U(-0.5, 0.5) 1.19.
    assert np.mean(scale) == pytest.approx(2.15 * 1.19 * 0.8, rel=0.35)


def test_doorways_are_open_and_walls_and_lintels_closed(small):
    spec = SMALL
    far = spec.extent / 2 - spec.wall          # the far outer wall's inner face
    ox, oz = spec.room_origin(0, 1)
    zc = oz + spec.room_size / 2
    start = np.array([ox + 0.5, 0.0, zc])
    along = np.array([[1.0, 0.0, 0.0]])

    def first_x(y, dz=0.0):
        t, tri = trace(small, start + [0, y, dz], along)
        assert np.isfinite(t[0])
        return (start[0] + t[0], small.materials[small.tri_material[tri[0]]].name)

    # Through every doorway of the row to the far outer wall, below the door's top.
    for y in (0.3, spec.door_height - 0.05):
        for dz in (0.0, spec.door_width / 2 - 0.05, -(spec.door_width / 2 - 0.05)):
            x, name = first_x(y, dz)
            assert x == pytest.approx(far) and name == "wall"
    first_wall = ox + spec.room_size - FRAME_DEPTH
    x, name = first_x(spec.door_height + 0.02)                  # the head over the doorway
    assert x == pytest.approx(first_wall) and name == "jamb"
    x, name = first_x(spec.door_height + 0.3)                   # the lintel
    assert x == pytest.approx(ox + spec.room_size) and name == "wall"
    x, name = first_x(1.0, spec.door_width / 2 + 0.04)          # a jamb
    assert x == pytest.approx(first_wall) and name == "jamb"
    x, name = first_x(1.0, spec.door_width / 2 + 0.5)           # the wall beside it
    assert x == pytest.approx(ox + spec.room_size) and name == "wall"


def test_outer_walls_are_closed(small):
    spec = SMALL
    ox, oz = spec.room_origin(1, 1)
    c = np.array([ox + spec.room_size / 2, 1.0, oz + spec.room_size / 2])
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1]], np.float64)
    t, _ = trace(small, c, dirs)   # from the middle room, through the doorways, to the walls
    np.testing.assert_allclose(t, spec.extent / 2 - spec.wall - (c[[0, 0, 2, 2]] * dirs.sum(1)),
                               rtol=1e-9)


def test_boxes_keep_off_the_lines_between_doorways():
    spec = RoomsSpec(rooms=5, grid=1, door_width=1.8, width=8, height=6)
    boxes = furniture_boxes(spec, np.random.default_rng(3))
    assert spec.rooms ** 2 <= len(boxes) <= 2 * spec.rooms ** 2
    counts = {}
    for lo, hi in boxes:
        i, j = (int((lo[k] + spec.extent / 2) // spec.pitch) for k in (0, 2))
        counts[i, j] = counts.get((i, j), 0) + 1
        ox, oz = spec.room_origin(i, j)
        cx, cz = ox + spec.room_size / 2, oz + spec.room_size / 2
        for k, centre, origin in ((0, cx, ox), (2, cz, oz)):
            # Wholly on one side of the doorway's strip, inside the room.
            assert lo[k] > centre + spec.door_width / 2 or hi[k] < centre - spec.door_width / 2
            assert origin + FRAME_DEPTH < lo[k] and hi[k] < origin + spec.room_size - FRAME_DEPTH
        assert lo[1] == 0 and 0 < hi[1] < spec.door_height
    assert len(counts) == spec.rooms ** 2 and set(counts.values()) <= {1, 2}


def test_camera_looks_through_the_doorway_into_lit_rooms(small):
    spec = SMALL
    cam = camera_record(small.sensor)[0]
    ox, oz = spec.room_origin(0, spec.camera_row)
    o = cam["origin"].astype(np.float64)
    assert ox < o[0] < ox + spec.room_size and oz < o[2] < oz + spec.room_size
    assert (spec.width, spec.height) == (small.sensor.width, small.sensor.height)
    # The centre of the image is beyond the first doorway; its corners are in the first room.
    fwd, right, up = (cam[k].astype(np.float64) for k in ("forward", "right", "up"))
    sx, sy = (g.ravel() for g in np.meshgrid([-1.0, 1.0], [-1.0, 1.0]))
    corners = fwd + sx[:, None] * cam["tan_x"] * right + sy[:, None] * cam["tan_y"] * up
    t, tri = trace(small, o, np.vstack([fwd, corners]))
    hits = o + t[:, None] * np.vstack([fwd, corners])
    assert hits[0, 0] > ox + spec.room_size + spec.wall
    assert np.all(hits[1:, 0] <= ox + spec.room_size + 1e-9)
    assert np.all(small.tri_light[tri] == -1)


def test_default_film_is_256_wide():
    assert (RoomsSpec().width, RoomsSpec().height) == (256, 192)


@pytest.mark.parametrize("kw, message", [
    ({"rooms": 1}, "rooms must be in 2..100"),
    ({"grid": 0}, "lights per room side"),
    ({"rooms": 100, "grid": 11}, "more than 1000000"),
    ({"door_width": 2.5}, "door width must be at most half the room"),
    ({"door_width": 0.0}, "door width must be positive"),
    ({"door_height": 2.9}, "door height must be at most"),
    ({"door_height": float("nan")}, "door height must be positive"),
    ({"grid": 10, "light_size": 0.5}, "light size must be in"),
])
def test_bad_specs_are_refused(kw, message):
    with pytest.raises(ManylightsError, match=message):
        RoomsSpec(**kw).validate()


def test_ten_to_the_two_to_five_lights():
    assert RoomsSpec(rooms=2, grid=5).validate().lights == 100
    assert RoomsSpec(rooms=16, grid=20).validate().lights == 102_400


def test_mitsuba_reads_it():
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    scene = mi.load_string(rooms_xml(SMALL))
    assert len(scene.emitters()) == SMALL.lights
    bbox = scene.bbox()
    assert bbox.max.y == pytest.approx(SMALL.room_height)
    assert bbox.max.x == pytest.approx(SMALL.extent / 2, rel=1e-5)


@pytest.mark.mitsuba
@pytest.mark.slow
def test_renders_as_mitsuba_renders_it():
    """Mitsuba 3 (scalar_rgb, direct) and ours (power), 1024 spp each, on 2 x 2 rooms at 32 x 24:
    the luminance Y of every 8 x 8 tile and of the whole image agree under Sidak-corrected
    z-tests at alpha 0.01 (|z| < 3.4). Each lit tile's standard error is below 2.5 % of its
    mean (asserted), so a difference of 10 % in one (z >= 4) fails it; a light facing the
    wrong way, a missing wall or a doorway in another place change tiles by far more."""
    mi = pytest.importorskip("mitsuba")
    from manylights.analysis.stats import normal_sf, sidak_alpha
    from manylights.renderer.accumulate import Accumulator
    from manylights.renderer.passes import Renderer
    y = np.array([0.212671, 0.715160, 0.072169])    # sRGB to Y, as Mitsuba's moment output
    spec = RoomsSpec(rooms=2, grid=3, width=32, height=24)
    text, spp = rooms_xml(spec), 1024
    mi.set_variant("scalar_rgb")
    integrator = mi.load_dict({"type": "moment", "nested": {"type": "direct"}})
    img = np.array(mi.render(mi.load_string(text), integrator=integrator, spp=spp, seed=11),
                   np.float64)
    m_mean, m_var = img[..., 4], np.maximum(img[..., 7] - img[..., 4] ** 2, 0) / (spp - 1)
    r = Renderer(scene_of(spec), "power")
    acc = Accumulator(r.num_pixels, channels=1)
    for first in range(0, spp, 32):
        acc.add((r.run_pass(12, first, 32).samples.astype(np.float64) @ y)[..., None])
    assert acc.nonfinite == 0
    o_mean = acc.mean().reshape(24, 32)
    o_var = acc.variance_of_mean().reshape(24, 32)

    def tiles(a):
        return np.append(a.reshape(3, 8, 4, 8).sum(axis=(1, 3)).ravel(), a.sum())

    n = np.append(np.full(12, 64.0), 768.0)
    dm, dv = tiles(m_mean - o_mean) / n, tiles(m_var + o_var) / n ** 2
    mean = tiles(o_mean) / n
    lit = mean > 0.05 * mean.max()
    assert lit.sum() >= 8 and np.all(np.sqrt(dv[lit]) < 0.025 * mean[lit])
    p = 2 * normal_sf(np.abs(dm) / np.sqrt(dv))
    assert p.min() > sidak_alpha(0.01, len(p)), (dm / np.sqrt(dv)).round(2)
