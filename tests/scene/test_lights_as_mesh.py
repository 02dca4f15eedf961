"""The generator's mesh form (`manylights generate --lights-as-mesh`): the lights as triangles
of binary PLY meshes, one per level of radiance. Its files load to the lights it drew (count,
corners, normals, radiance, power, enclosures); they are the same lights, bit for bit, as
the same triangles written one `<shape>` element each; and Mitsuba 3 reads the files too."""

import math

import numpy as np
import pytest

from manylights.cli import main as cli_main
from manylights.constants import LIGHT_TRIANGLE
from manylights.errors import ManylightsError
from manylights.renderer.records import light_power
from manylights.scene.generate import (RADIANCE_LEVELS, ManyLightsSpec, draw_lights,
                                       light_triangles, many_lights_xml, radiance_levels)
from manylights.scene.meshes import load_ply
from manylights.scene.mitsuba_xml import load_scene, parse_scene_string
from manylights.scene.ply_writer import boxes_ply, triangles_ply

SPEC = dict(lights=300, layout="ceiling", total_light_area=2.5, occluded=0.2, seed=4,
            width=8, height=6)
FLAGS = ["-n", "300", "--layout", "ceiling", "--total-light-area", "2.5", "--occluded", "0.2",
         "--seed", "4", "--width", "8", "--height", "6"]
# The scene's other triangles: the floor, the ceiling (2 each) and three boxes (12 each).
OTHER_TRIANGLES = 2 + 2 + 3 * 12


def generate(tmp_path, *extra):
    out = tmp_path / "hall.xml"
    assert cli_main(["generate", *FLAGS, "--lights-as-mesh", *extra, "-o", str(out)]) == 0
    return out


def in_file_order(spec, levels=RADIANCE_LEVELS):
    """The drawn lights' indices in the order the meshes hold them: level by level, each
    level's in the order drawn."""
    level, _ = radiance_levels(spec, draw_lights(spec), levels)
    return np.argsort(level, kind="stable"), level


def test_mesh_form_loads_the_drawn_lights(tmp_path):
    spec = ManyLightsSpec(**SPEC)
    scene = load_scene(generate(tmp_path))
    drawn = draw_lights(spec)
    order, level = in_file_order(spec)
    lights = scene.lights
    assert len(lights) == spec.lights
    assert np.all(lights.type == LIGHT_TRIANGLE)
    # Corners and edges: the drawn triangles, rounded to the file's float32.
    tris = light_triangles(spec, drawn)[order].astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(lights.p, tris[:, 0])
    np.testing.assert_array_equal(lights.e1, tris[:, 1] - tris[:, 0])
    np.testing.assert_array_equal(lights.e2, tris[:, 2] - tris[:, 0])
    np.testing.assert_allclose(lights.normal, drawn.normals[order], atol=1e-5)
    np.testing.assert_allclose(lights.area, spec.side ** 2 / 2, rtol=1e-5)
    # Radiance: each level's mean of its lights', doubled for the half-size triangles.
    for k in np.unique(level):
        mine = level[order] == k
        expect = 2 * drawn.radiance[level == k].mean(axis=0)
        np.testing.assert_allclose(lights.emission[mine], np.broadcast_to(expect, (mine.sum(), 3)),
                                   rtol=1e-8)
    # Every light is its own triangle of geometry; the enclosures 12 triangles each.
    assert scene.num_triangles == spec.lights + 12 * int(drawn.occluded.sum()) + OTHER_TRIANGLES
    assert np.array_equal(np.sort(scene.tri_light[scene.tri_light >= 0]),
                          np.arange(spec.lights))


def test_mesh_form_is_the_xml_form_halved_with_the_same_power():
    """The same corners, edges and normals as the rectangles of the XML form (to float32),
    and the same total power: a light's half area times twice its level's mean radiance."""
    spec = ManyLightsSpec(**SPEC)
    xml = parse_scene_string(many_lights_xml(spec), path="<xml>").lights
    tris = light_triangles(spec, draw_lights(spec))
    np.testing.assert_allclose(tris[:, 0], xml.p, atol=1e-7)
    np.testing.assert_allclose(tris[:, 1] - tris[:, 0], xml.e1, atol=1e-7)
    np.testing.assert_allclose(tris[:, 2] - tris[:, 0], xml.e2, atol=1e-7)
    level, radiance = radiance_levels(spec, draw_lights(spec), RADIANCE_LEVELS)
    mesh_power = math.pi * (spec.side ** 2 / 2) * radiance[level].sum(axis=0)
    xml_power = math.pi * (xml.area[:, None] * xml.emission).sum(axis=0)
    np.testing.assert_allclose(mesh_power, xml_power, rtol=1e-5)


def test_mesh_form_total_power_from_the_files(tmp_path):
    spec = ManyLightsSpec(**SPEC)
    mesh = load_scene(generate(tmp_path)).lights
    xml = parse_scene_string(many_lights_xml(spec), path="<xml>").lights
    assert light_power(mesh).sum() == pytest.approx(light_power(xml).sum(), rel=1e-5)


def _obj_text(tri: np.ndarray) -> str:
    # repr of a float64 parses back to the same float64, so the OBJ holds the PLY's values.
    return "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in tri.tolist()) + "f 1 2 3\n"


def test_mesh_form_round_trips_against_one_shape_element_a_light(tmp_path):
    """The drawn triangles (rounded to float32, as the PLY holds them) written again, one
    `<shape type='obj'>` element and file a light with its mesh's radiance, in the meshes'
    order: the same Lights arrays and triangles, bit for bit, as the meshes give."""
    spec = ManyLightsSpec(**SPEC)
    path = generate(tmp_path, "--radiance-levels", "4")
    scene = load_scene(path)
    order, level = in_file_order(spec, 4)
    tris = light_triangles(spec, draw_lights(spec)).astype(np.float32).astype(np.float64)
    lines = path.read_text().splitlines()
    mesh_shapes = [line for line in lines if 'type="ply"' in line and "lights-" in line]
    assert len(mesh_shapes) == 4
    radiance = {int(line.split("lights-")[1].split(".")[0]):
                line.split('<rgb name="radiance" value="')[1].split('"')[0] for line in mesh_shapes}
    elements = []
    for i in order:
        obj = tmp_path / f"light-{i}.obj"
        obj.write_text(_obj_text(tris[i]))
        elements.append(f'  <shape type="obj"><string name="filename" value="{obj.name}"/>'
                        f'<ref id="black"/><emitter type="area"><rgb name="radiance" '
                        f'value="{radiance[level[i]]}"/></emitter></shape>')
    first = lines.index(mesh_shapes[0])
    rest = [line for line in lines[first:] if line not in mesh_shapes]
    alone = tmp_path / "alone.xml"
    alone.write_text("\n".join(lines[:first] + elements + rest) + "\n")
    other = load_scene(alone)
    assert len(other.lights) == len(scene.lights) == spec.lights
    for field in ("type", "p", "e1", "e2", "emission"):
        a, b = getattr(scene.lights, field), getattr(other.lights, field)
        assert a.dtype == b.dtype and np.array_equal(a, b), field
    for field in ("triangles", "tri_light", "tri_material"):
        assert np.array_equal(getattr(scene, field), getattr(other, field)), field


def test_radiance_levels_split_the_decades():
    spec = ManyLightsSpec(lights=2000, seed=2)
    drawn = draw_lights(spec)
    level, radiance = radiance_levels(spec, drawn, 8)
    assert level.min() == 0 and level.max() == 7
    # Equal steps of half a decade: the levels' mean power rises by about 10^0.5 a step.
    ratio = radiance[1:, 1] / radiance[:-1, 1]
    assert np.all((ratio > 10 ** 0.3) & (ratio < 10 ** 0.7))
    flat = ManyLightsSpec(lights=50, decades=0.0)
    assert np.all(radiance_levels(flat, draw_lights(flat), 8)[0] == 0)
    with pytest.raises(ManylightsError, match="radiance levels"):
        radiance_levels(spec, drawn, 0)


def test_ply_writer_files_read_back(tmp_path):
    rng = np.random.default_rng(0)
    tris = rng.normal(size=(7, 3, 3))
    (tmp_path / "t.ply").write_bytes(triangles_ply(tris))
    np.testing.assert_array_equal(load_ply(tmp_path / "t.ply"),
                                  tris.astype(np.float32).astype(np.float64))
    lo, hi = np.array([[0.0, 0, 0], [2, 2, 2]]), np.array([[1.0, 1, 1], [3, 4, 5]])
    (tmp_path / "b.ply").write_bytes(boxes_ply(lo, hi))
    boxes = load_ply(tmp_path / "b.ply").reshape(2, 12, 3, 3)
    for b, (l, h) in zip(boxes, zip(lo, hi)):
        assert np.all((b >= l) & (b <= h))
        n = np.cross(b[:, 1] - b[:, 0], b[:, 2] - b[:, 0])
        outward = ((b.mean(axis=1) - (l + h) / 2) * n).sum(axis=1)
        assert np.all(outward > 0)
        assert np.abs(n).sum(axis=1).sum() / 2 == pytest.approx(2 * np.sum(
            [(h - l)[i] * (h - l)[j] for i, j in ((0, 1), (1, 2), (0, 2))]))


@pytest.mark.parametrize("argv, message", [
    (["--layout", "rooms", "--lights-as-mesh"],
     "--lights-as-mesh does not apply to --layout rooms"),
    (["--radiance-levels", "4"], "--radiance-levels applies to --lights-as-mesh only"),
    (["--lights-as-mesh", "--radiance-levels", "0"], "radiance levels must be in 1..1000"),
])
def test_mesh_flags_are_refused_where_they_do_not_apply(tmp_path, capsys, argv, message):
    out = tmp_path / "x.xml"
    assert cli_main(["generate", *argv, "-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.mitsuba
def test_mitsuba_reads_the_mesh_form(tmp_path):
    """Mitsuba 3 loads the same files: one emitter a level, the same emitting area."""
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    path = generate(tmp_path, "--radiance-levels", "4")
    ours = load_scene(path)
    theirs = mi.load_file(str(path))
    emitting = [s for s in theirs.shapes() if s.emitter() is not None]
    assert len(emitting) == 4
    assert sum(s.face_count() for s in emitting) == len(ours.lights)
    assert sum(s.surface_area() for s in emitting) == pytest.approx(ours.lights.area.sum(),
                                                                     rel=1e-5)
