"""benchmarks/light_visibility.py: its classification of (point, light) pairs on scenes whose
answer is known (one wall between a point and a light; a light behind a point; a wall that
hides two thirds of a light), against a brute-force tracer on a generated rooms scene, and
its mass shares, which must sum to 1 for every estimator. Nothing here is timed."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from manylights.accel.bvh import intersect_brute
from manylights.scene.mitsuba_xml import parse_scene_string
from manylights.scene.rooms import RoomsSpec, rooms_xml

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture(scope="module")
def lv():
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location("bench_light_visibility",
                                                      BENCH / "light_visibility.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(BENCH))


def box(lo, hi):
    lo, hi = np.array(lo, float), np.array(hi, float)
    h, c = (hi - lo) / 2, (hi + lo) / 2
    return (f'<shape type="cube"><transform name="to_world"><scale x="{h[0]}" y="{h[1]}" '
            f'z="{h[2]}"/><translate x="{c[0]}" y="{c[1]}" z="{c[2]}"/></transform></shape>')


# One light, 0.4 square, facing down at y = 2 over x = 1; a wall 3 high in the plane x = 0,
# from z = -2 to `wall_z1`.
def wall_scene(wall_z1):
    return parse_scene_string(f"""<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="60"/>
    <transform name="to_world"><lookat origin="0 1 5" target="0 1 0" up="0 1 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
  </sensor>
  {box([-0.05, 0, -2], [0.05, 3, wall_z1])}
  <shape type="rectangle"><transform name="to_world"><scale value="0.2"/><rotate x="1" angle="90"/>
    <translate x="1" y="2" z="0"/></transform>
    <emitter type="area"><rgb name="radiance" value="1"/></emitter></shape>
</scene>""", path="<wall>")


def point(p, n):
    return np.concatenate([p, n, [0.5, 0.5, 0.5]])


def test_one_wall_between_point_and_light_is_occluded(lv):
    scene = wall_scene(2.0)
    up = [0.0, 1.0, 0.0]
    pts = np.array([point([-1.0, 0, 0], up),                # behind the wall: occluded
                    point([2.0, 0, 0], up),                 # beside the light: visible
                    point([-1.0, 0, 0], [0.0, -1.0, 0]),    # light behind its tangent plane
                    point([1.0, 2.5, 0], up),               # above the light: behind its back
                    point([1.05, 0.0, 0], [-1.0, 0, 0])])   # part of the light above its horizon
    tracer = lv.PoclTracer(scene)
    for s in (1, 3):
        can, blocked = lv.classify(scene, pts, tracer, s)
        np.testing.assert_array_equal(can[:, 0], [True, True, False, False, True])
        np.testing.assert_array_equal(blocked[:, 0], [1.0, 0.0, 0.0, 0.0, 0.0])
    shares = lv.mass_shares(np.ones((1, 1)), can[:1], blocked[:1])
    assert (shares["cannot"], shares["occluded"], shares["visible"]) == (0.0, 1.0, 0.0)
    shares = lv.mass_shares(np.ones((4, 1)), can[:4], blocked[:4])
    assert (shares["cannot"], shares["occluded"], shares["visible"]) == (0.5, 0.25, 0.25)


def test_a_wall_over_part_of_the_light_blocks_that_share_of_its_rays(lv):
    """The wall ends at z = 0.02: of the 3 x 3 points on the light (z = -2/15, 0, 2/15) the
    rays to the first two rows cross it, those to the third pass beside it."""
    scene = wall_scene(0.02)
    pts = np.array([point([-1.0, 0, 0], [0.0, 1.0, 0])])
    tracer = lv.PoclTracer(scene)
    can, blocked = lv.classify(scene, pts, tracer, 3)
    assert can[0, 0] and blocked[0, 0] == pytest.approx(2 / 3)
    can, blocked = lv.classify(scene, pts, tracer, 1)   # the centre's ray crosses the wall
    assert can[0, 0] and blocked[0, 0] == 1.0
    shares = lv.mass_shares(np.ones((1, 1)), *lv.classify(scene, pts, tracer, 3))
    assert shares["occluded"] == pytest.approx(2 / 3) and shares["partly"] == 1.0


@pytest.fixture(scope="module")
def rooms():
    return parse_scene_string(rooms_xml(RoomsSpec(rooms=2, grid=3, width=16, height=12)),
                              path="<rooms>")


def test_centre_rays_agree_with_a_brute_force_tracer(lv, rooms):
    tracer = lv.PoclTracer(rooms)
    pts = lv.shading_points(rooms, tracer, 12, seed=4)
    can, blocked = lv.classify(rooms, pts, tracer, 1)
    lights = rooms.lights
    centre = lights.p + (lights.e1 + lights.e2) / 2
    kk, ll = np.nonzero(can)
    x, n = pts[kk, :3], pts[kk, 3:6]
    eps = 1e-5 * (1 + np.abs(x).max(axis=1))
    o = x + n * eps[:, None]
    to = centre[ll] - o
    length = np.linalg.norm(to, axis=1)
    t, _ = intersect_brute(rooms.triangles, o, to / length[:, None], 0.0, length - 2 * eps)
    brute = np.isfinite(t)
    assert 0.1 < brute.mean() < 0.9           # both outcomes are tested
    assert (blocked[kk, ll] == brute).mean() >= 0.99


def test_points_are_shaded_surfaces_the_camera_sees(lv, rooms):
    tracer = lv.PoclTracer(rooms)
    pts = lv.shading_points(rooms, tracer, 40, seed=2)
    assert pts.shape == (40, 9)
    np.testing.assert_allclose(np.linalg.norm(pts[:, 3:6], axis=1), 1.0)
    assert np.all(pts[:, 6:] > 0)              # no light's black surface
    assert np.array_equal(pts, lv.shading_points(rooms, tracer, 40, seed=2))


def test_shares_sum_to_one_for_every_estimator(lv, rooms):
    r = lv.measure(rooms, ["uniform", "power", "tree"], points=30, light_points=2, seed=1)
    assert r["points"] == 30 and r["lights"] == 36
    for name, e in r["estimators"].items():
        total = e["cannot"] + e["occluded"] + e["visible"]
        assert total == pytest.approx(1.0, abs=1e-9), name
        assert all(0 <= e[c] <= 1 for c in ("cannot", "occluded", "visible", "partly")), name
        assert e["total_mass"] == pytest.approx(30 - e["no_light_points"], rel=1e-5)
    # Some pairs of each class: two rooms with a wall between them.
    assert all(r["pairs"][c] > 0.01 for c in ("cannot", "occluded", "visible"))
    assert r["estimators"]["uniform"]["occluded"] == pytest.approx(r["pairs"]["occluded"])
    # The tree gives no mass to a light behind a point (its bounds are exact there).
    assert r["estimators"]["tree"]["cannot"] < r["estimators"]["uniform"]["cannot"]


def test_an_estimator_without_a_pmf_is_refused(lv):
    with pytest.raises(SystemExit, match="ris has no pmf"):
        lv.estimator_names("uniform,ris")
