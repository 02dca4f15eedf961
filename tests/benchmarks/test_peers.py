"""The render-peer benchmark's conversion and measuring helpers (benchmarks/peers/), which
need no peer installed: the camera mapping to Blender, the mesh and emission conversion
for Cycles, Mitsuba's emitter weights, reading error curves, a sweep's fixed cost and
render phase, and the shared reference."""

import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from manylights.renderer.records import LUMINANCE, camera_record, light_power
from manylights.scene.generate import ManyLightsSpec, many_lights_xml
from manylights.scene.model import Sensor
from manylights.scene.mitsuba_xml import load_scene, parse_scene_string

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from peers import conversion  # noqa: E402
from peers.mitsuba_peer import tag_area_emitters  # noqa: E402
from peers.quality import agreement, error_at  # noqa: E402
from peers.reference import reference  # noqa: E402
from peers.sweep import Point, fixed_cost, go_on, render_phase, time_to  # noqa: E402

from manylights.analysis.metrics import relmse  # noqa: E402

CORNELL = ROOT / "scenes" / "cornell-36.xml"


def our_ray(rec, px, py):
    """The primary ray direction of cl/renderer/camera.cl through film point (px, py)."""
    sx = (2.0 * px / rec["width"] - 1.0) * rec["tan_x"]
    sy = (1.0 - 2.0 * py / rec["height"]) * rec["tan_y"]
    d = rec["forward"] + sx * rec["right"] + sy * rec["up"]
    return d / np.linalg.norm(d)


def look_at(origin, target, up):
    """A Mitsuba lookat to_world (local +z forward, +x = up x forward, +y completes)."""
    f = np.subtract(target, origin, dtype=float)
    f /= np.linalg.norm(f)
    left = np.cross(up, f)
    left /= np.linalg.norm(left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, np.cross(f, left), f, origin
    return m


@pytest.mark.parametrize("fov_axis", ["x", "y", "diagonal", "smaller", "larger"])
@pytest.mark.parametrize("size", [(64, 48), (48, 64), (32, 32)])
def test_blender_camera_sees_what_ours_sees(fov_axis, size):
    w, h = size
    sensor = Sensor(to_world=look_at([1.0, 2.0, 3.0], [0.2, -0.5, 0.1], [0.1, 1.0, 0.0]),
                    fov=47.0, fov_axis=fov_axis, width=w, height=h, spp=1)
    rec = camera_record(sensor)[0]
    tan_x, tan_y = conversion.half_angle_tangents(47.0, fov_axis, w, h)
    assert tan_x == pytest.approx(float(rec["tan_x"]), rel=1e-6)
    assert tan_y == pytest.approx(float(rec["tan_y"]), rel=1e-6)
    cam = conversion.blender_camera(sensor)
    # A rotation with a right-handed frame: Blender's camera looks down its local -z.
    lin = cam.matrix_world[:3, :3]
    np.testing.assert_allclose(lin @ lin.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(lin) == pytest.approx(1.0)
    for px, py in [(0.0, 0.0), (w, 0.0), (0.0, h), (w / 2, h / 2), (0.3 * w, 0.8 * h)]:
        np.testing.assert_allclose(conversion.camera_ray(cam, px, py), our_ray(rec, px, py),
                                   atol=1e-6)


def test_blender_camera_of_cornell_36():
    scene = load_scene(CORNELL)
    cam = conversion.blender_camera(scene.sensor)
    # fov 39.3 degrees on the y axis of a square film: the same angle horizontally.
    assert math.degrees(cam.angle_x) == pytest.approx(39.3)
    np.testing.assert_allclose(cam.matrix_world[:3, 3], [0.0, 1.0, 3.85])
    # Looking down -z of the camera is looking towards the box at the origin (-z world).
    np.testing.assert_allclose(-cam.matrix_world[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)


def test_mesh_slots_keep_every_triangle_its_material_and_light():
    scene = parse_scene_string(many_lights_xml(ManyLightsSpec(lights=40, occluded=0.25, seed=3)))
    slots = conversion.mesh_slots(scene)
    t = scene.num_triangles
    np.testing.assert_array_equal(slots.vertices[slots.faces].reshape(t, 3, 3), scene.triangles)
    pairs = np.array(slots.slots)[slots.face_slot]
    np.testing.assert_array_equal(pairs[:, 0], scene.tri_material)
    np.testing.assert_array_equal(pairs[:, 1], scene.tri_light)
    lights_in_slots = sorted(l for _, l in slots.slots if l >= 0)
    assert lights_in_slots == list(range(len(scene.lights)))   # one slot per light
    # Winding kept: Blender's face normal (right-handed, as ours) is the light's normal.
    tri = slots.vertices[slots.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    emissive = scene.tri_light >= 0
    n_light = scene.lights.normal[scene.tri_light[emissive]]
    cos = np.sum(n[emissive] * n_light, axis=1) / np.linalg.norm(n[emissive], axis=1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)


def test_cycles_strength_reproduces_the_radiance():
    for radiance in ([61.328848, 52.1295208, 50.2896554], [0.0, 1e-3, 2e-3], [5.0, 5.0, 5.0]):
        colour, strength = conversion.cycles_strength(radiance, radiance_per_strength=2.0)
        assert colour.max() == pytest.approx(1.0) and colour.min() >= 0.0
        np.testing.assert_allclose(colour * strength * 2.0, radiance, rtol=1e-12)
    colour, strength = conversion.cycles_strength([0.0, 0.0, 0.0])
    assert strength == 0.0 and not colour.any()


def test_emitter_power_is_our_power_estimators_weight():
    np.testing.assert_array_equal(conversion.LUMINANCE, LUMINANCE)
    scene = load_scene(CORNELL)
    lights = scene.lights
    ours = light_power(lights)
    theirs = [conversion.emitter_power(a, r) for a, r in zip(lights.area, lights.emission)]
    np.testing.assert_allclose(theirs, ours, rtol=1e-12)


def test_tag_area_emitters_in_document_order():
    xml = """<scene version="3.0.0">
  <shape type="rectangle"><emitter type="area"><rgb name="radiance" value="1 2 3"/></emitter></shape>
  <emitter type="point"><point name="position" value="0 1 0"/></emitter>
  <shape type="cube"><emitter  type="area" /></shape>
</scene>"""
    tagged = tag_area_emitters(xml)
    emitters = ET.fromstring(tagged).iter("emitter")
    assert [(e.get("type"), e.get("id")) for e in emitters] == [
        ("area", "__peer_emitter_0"), ("point", None), ("area", "__peer_emitter_1")]
    weighted = ET.fromstring(tag_area_emitters(xml, {"__peer_emitter_0": 0.25,
                                                     "__peer_emitter_1": 7.5}))
    weights = {e.get("id"): [f.get("value") for f in e.findall("float")
                             if f.get("name") == "sampling_weight"]
               for e in weighted.iter("emitter")}
    assert weights == {"__peer_emitter_0": ["0.25"], None: [], "__peer_emitter_1": ["7.5"]}
    with pytest.raises(ValueError):
        tag_area_emitters('<scene><emitter type="area" id="mine"/></scene>')


def test_tagging_keeps_the_scene_our_parser_reads():
    """Only attributes and children of emitters change: the geometry Mitsuba loads is that of
    the untouched file (checked by loading the untagged parts with our parser)."""
    text = CORNELL.read_text()
    tagged = tag_area_emitters(text)
    assert tagged.count('id="__peer_emitter_') == 36
    untagged = tagged
    for k in range(36):
        untagged = untagged.replace(f' id="__peer_emitter_{k}"', "")
    assert untagged == text


def test_error_at_is_exact_on_a_power_law_and_never_extrapolates():
    t = [0.5, 1.0, 2.0, 4.0, 8.0]
    e = [0.3 / x for x in t]
    assert error_at(t, e, 3.0) == pytest.approx(0.1)
    assert error_at(t, e, 8.0) == pytest.approx(0.3 / 8)
    assert error_at(t, e, 10.0) is None
    assert error_at(t, e, 0.25) is None


def test_agreement_separates_noise_from_bias():
    """Statistically, with a fixed seed: two noisy renders of the reference image have a
    bias floor near zero; a renderer 5 % too bright has the floor of that scale."""
    rng = np.random.default_rng(7)
    truth = rng.uniform(0.2, 2.0, (48, 64, 3))
    sigma = 0.05 * truth
    ref = {"mean": truth + rng.normal(0, 0.01, truth.shape) * truth,
           "variance": (0.01 * truth) ** 2}
    a = truth + rng.normal(0, 1, truth.shape) * sigma
    b = truth + rng.normal(0, 1, truth.shape) * sigma
    fair = agreement(a, b, ref)
    expected_noise = float(np.mean(sigma**2 / (ref["mean"] ** 2 + 1e-2)))
    assert fair["own_noise"] == pytest.approx(expected_noise, rel=0.05)
    assert abs(fair["bias_floor"]) < 0.05 * fair["own_noise"]
    np.testing.assert_allclose(fair["mean_ratio"], 1.0, atol=2e-3)
    biased = agreement(1.05 * a, 1.05 * b, ref)
    floor = float(np.mean((0.05 * truth) ** 2 / (ref["mean"] ** 2 + 1e-2)))
    assert biased["bias_floor"] == pytest.approx(floor, rel=0.15)
    np.testing.assert_allclose(biased["mean_ratio"], 1.05, atol=3e-3)


@pytest.mark.parametrize("size", [(128, 96), (96, 128)])
def test_luxcore_camera_spans_the_shorter_side(size):
    w, h = size
    sensor = Sensor(to_world=look_at([0.0, 4.4, 7.6], [0.0, 0.3, 0.0], [0.0, 1.0, 0.0]),
                    fov=55.0, fov_axis="x", width=w, height=h, spp=1)
    rec = camera_record(sensor)[0]
    cam = conversion.luxcore_camera(sensor)
    half = math.tan(math.radians(cam["fov"]) / 2)
    assert half == pytest.approx(min(float(rec["tan_x"]), float(rec["tan_y"])), rel=1e-6)
    forward = cam["target"] - cam["origin"]
    np.testing.assert_allclose(forward, rec["forward"], atol=1e-6)
    np.testing.assert_allclose(cam["up"], rec["up"], atol=1e-6)
    x0, x1, y0, y1 = cam["screenwindow"]
    assert (x1 - x0) / (y1 - y0) == pytest.approx(w / h)
    assert min(x1 - x0, y1 - y0) == pytest.approx(2.0)
    assert (y0 + y1) / 2 == pytest.approx(-(y1 - y0) / h)   # moved one pixel row


def test_agreement_with_half_the_spp_in_the_second_render():
    """b at half a's spp has twice its variance: a's own noise is then the pair's mean
    squared difference over 3, not 2 (fixed seed; 9216 pixels x 3 channels put the
    estimate within a few percent)."""
    rng = np.random.default_rng(11)
    truth = rng.uniform(0.2, 2.0, (48, 64, 3))
    ref = {"mean": truth, "variance": np.zeros_like(truth)}
    sigma = 0.05 * truth
    a = truth + rng.normal(0, 1, truth.shape) * sigma
    b = truth + rng.normal(0, 1, truth.shape) * sigma * math.sqrt(2.0)
    got = agreement(a, b, ref, b_variance_ratio=2.0)
    expected = float(np.mean(sigma**2 / (truth**2 + 1e-2)))
    assert got["own_noise"] == pytest.approx(expected, rel=0.05)
    assert abs(got["bias_floor"]) < 0.05 * expected
    # Taken as equal spp, the noise would be 1.5x too high and the floor clearly negative.
    assert agreement(a, b, ref)["bias_floor"] < -0.3 * expected


def _linear_calls(fixed, per_spp, spps, own_timer):
    return [Point(s, fixed + per_spp * s, per_spp * s if own_timer else None, 1.0 / s)
            for s in spps]


def test_fixed_cost_from_an_own_timer_is_wall_less_render_phase():
    pts = _linear_calls(0.3, 0.02, [1, 2, 4, 8, 16], own_timer=True)
    pts[2].wall_s += 0.5   # one call slowed by load: the median keeps the fixed cost
    fc = fixed_cost(pts, [0.32, 0.32, 0.31])
    assert fc["own_fixed_s"] == pytest.approx(0.3)
    assert fc["own_per_spp_s"] == pytest.approx(0.02)
    assert fc["call_1spp_s"] == pytest.approx(0.32)
    # The wall-time line through the 1-spp call and the largest one gives the same costs.
    assert fc["slope_per_spp_s"] == pytest.approx(0.02)
    assert fc["slope_fixed_s"] == pytest.approx(0.3)
    assert render_phase(pts) == pytest.approx([0.02 * s for s in [1, 2, 4, 8, 16]])


def test_fixed_cost_without_an_own_timer_is_the_line_through_one_spp_and_the_largest():
    pts = _linear_calls(0.25, 0.04, [1, 2, 4, 8, 64], own_timer=False)
    fc = fixed_cost(pts, [0.29, 0.29, 0.5])
    assert "own_fixed_s" not in fc
    assert fc["slope_per_spp_s"] == pytest.approx(0.04)
    assert fc["slope_fixed_s"] == pytest.approx(0.25)
    phase = render_phase(pts, fc["slope_fixed_s"])
    assert phase == pytest.approx([0.04 * s for s in [1, 2, 4, 8, 64]])
    with pytest.raises(ValueError):
        fixed_cost(pts[:1], [0.29])   # one spp only: the two costs cannot be told apart


def test_time_to_target_reads_the_render_phase_not_the_wall():
    """relMSE = 1 / spp: 0.01 at 100 spp; a renderer of 0.02 s per sample and 0.3 s per
    call gets there in 2 s of render phase and 2.3 s of wall time (the fixed cost added
    once: interpolation in log wall time between 64 and 128 spp is not exact, so rel 2 %)."""
    pts = _linear_calls(0.3, 0.02, [1, 2, 4, 8, 16, 32, 64, 128], own_timer=True)
    fc = fixed_cost(pts, [0.32])
    t = time_to(render_phase(pts, fc["slope_fixed_s"]), pts, 0.01)
    assert t["how"] == "interpolated" and t["seconds"] == pytest.approx(2.0)
    tw = time_to([p.wall_s for p in pts], pts, 0.01)
    assert tw["seconds"] == pytest.approx(2.3, rel=0.02)
    assert time_to([p.wall_s for p in pts[:6]], pts[:6], 0.01)["seconds"] is None   # no extrapolation


def test_go_on_stops_below_the_error_at_the_call_limit_and_the_spp_cap():
    def pt(spp, wall, e):
        return [Point(spp, wall, None, e)]
    assert go_on(pt(8, 1.0, 0.02), 0.005, 10.0, 1024)
    assert not go_on(pt(8, 1.0, 0.004), 0.005, 10.0, 1024)     # below half the target
    assert not go_on(pt(8, 6.0, 0.02), 0.005, 10.0, 1024)      # the next call would take ~12 s
    assert not go_on(pt(1024, 1.0, 0.02), 0.005, 10.0, 1024)   # spp cap


def test_reference_halves_give_its_expected_error_and_are_cached(tmp_path):
    """A fake renderer, truth + N(0, 1) * 0.3 truth / sqrt(spp): the reference's expected
    relMSE from its two halves is within 10 % of its true relMSE (fixed seed, 3072
    values), it stops at the target, and a second call reuses the cached file."""
    rng = np.random.default_rng(5)
    truth = rng.uniform(0.5, 2.0, (32, 32, 3))
    calls = []

    def render_one(spp, seed):
        calls.append((spp, seed))
        g = np.random.default_rng(seed)
        return truth + g.normal(0, 1, truth.shape) * 0.3 * truth / math.sqrt(spp)

    scene = tmp_path / "scene.xml"
    scene.write_text("<scene/>")
    ref = reference(render_one, "fake", "1", scene, target=1e-3, budget_s=60.0,
                    cache=tmp_path, chunk=16, log=lambda _: None)
    assert not ref["cached"] and ref["expected_relmse"] <= 1e-3
    assert len({s for _, s in calls}) == len(calls)   # every call a seed of its own
    assert ref["spp"] == sum(s for s, _ in calls)
    assert ref["expected_relmse"] == pytest.approx(relmse(ref["mean"], truth), rel=0.1)
    n = len(calls)
    again = reference(render_one, "fake", "1", scene, target=1e-3, budget_s=60.0,
                      cache=tmp_path, chunk=16, log=lambda _: None)
    assert again["cached"] and len(calls) == n
    np.testing.assert_array_equal(again["mean"], ref["mean"])
    # Another version of the renderer is not served the cached image.
    reference(render_one, "fake", "2", scene, target=1e-3, budget_s=60.0, cache=tmp_path,
              chunk=16, log=lambda _: None)
    assert len(calls) > n
