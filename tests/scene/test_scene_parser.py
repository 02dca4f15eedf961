"""The Mitsuba XML subset parser, its transforms and mesh loaders (host only)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from manylights.scene import transform as tf
from manylights.errors import SceneError
from manylights.scene.meshes import load_obj, load_ply
from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_POINT, LIGHT_TRIANGLE
from manylights.scene.mitsuba_xml import load_scene, parse_scene_string

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"
SENSOR = '<sensor type="perspective"><float name="fov" value="40"/></sensor>'


def xml(body: str, sensor: str = SENSOR) -> str:
    return f'<scene version="3.0.0">\n{sensor}\n{body}\n</scene>\n'


def parse(body: str, **kw):
    return parse_scene_string(xml(body), **kw)


def tri_normals(tris: np.ndarray) -> np.ndarray:
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def first_hits(origins: np.ndarray, dirs: np.ndarray, tris: np.ndarray):
    """(t, triangle index) of the nearest hit of each ray (inf, -1 where none)."""
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    p = np.cross(dirs[:, None], e2[None])
    det = np.einsum("tk,rtk->rt", e1, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = origins[:, None] - v0[None]
        u = np.einsum("rtk,rtk->rt", s, p) * inv
        q = np.cross(s, e1[None])
        v = np.einsum("rk,rtk->rt", dirs, q) * inv
        t = np.einsum("tk,rtk->rt", e2, q) * inv
    hit = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
    t = np.where(hit, t, np.inf)
    idx = np.argmin(t, axis=1)
    best = t[np.arange(len(t)), idx]
    return best, np.where(np.isfinite(best), idx, -1)


def ray(mi, o, d):
    return mi.Ray3f(mi.Point3f(*map(float, o)), mi.Vector3f(*map(float, d)))


@pytest.fixture(scope="module")
def mi():
    mitsuba = pytest.importorskip("mitsuba")
    mitsuba.set_variant("scalar_rgb")
    return mitsuba


# ------------------------------------------------------------------------------ cornell-36

def test_cornell_36_loads():
    s = load_scene(CORNELL)
    assert s.path == str(CORNELL)
    assert s.integrator == "direct" and not s.hide_emitters
    assert len(s.lights) == 36
    assert (s.lights.type == LIGHT_PARALLELOGRAM).all()
    assert s.lights.type.dtype == np.int32 and s.lights.p.dtype == np.float64
    np.testing.assert_allclose(s.lights.area, 0.01, rtol=1e-9)
    np.testing.assert_allclose(s.lights.normal, np.tile([0.0, -1.0, 0.0], (36, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(s.lights.e1, axis=1), 0.1, rtol=1e-9)
    assert (s.lights.emission > 0).all()
    # 15 walls and box faces plus 36 light rectangles, two triangles each.
    assert s.triangles.shape == (102, 3, 3) and s.skipped_degenerate == 0
    assert s.tri_material.dtype == np.int32 and s.tri_light.dtype == np.int32
    assert (s.tri_light[:30] == -1).all()
    np.testing.assert_array_equal(np.bincount(s.tri_light[30:]), np.full(36, 2))
    lit = s.triangles[s.tri_light >= 0]
    np.testing.assert_allclose(tri_normals(lit), s.lights.normal[s.tri_light[s.tri_light >= 0]],
                               atol=1e-12)
    assert [m.name for m in s.materials] == ["white", "red", "green", "__black"]
    assert {s.materials[i].name for i in s.tri_material[30:]} == {"__black"}

    cam = s.sensor
    assert (cam.width, cam.height, cam.spp) == (256, 256, 64)
    assert cam.fov == pytest.approx(39.3) and cam.fov_axis == "y"
    np.testing.assert_allclose(cam.to_world[:3, 3], [0, 1, 3.85])
    np.testing.assert_allclose(cam.to_world[:3, 2], [0, 0, -1])   # looks along -z
    np.testing.assert_allclose(cam.to_world[:3, 0], [-1, 0, 0])   # image left is -x
    np.testing.assert_allclose(cam.to_world[:3, 1], [0, 1, 0])


def test_cornell_36_matches_mitsuba(mi):
    """Rays from the camera hit the same surface at the same distance with the same
    (shading) normal in Mitsuba's own loading of the file, and the camera agrees."""
    s = load_scene(CORNELL)
    ms = mi.load_file(str(CORNELL))
    np.testing.assert_allclose(np.array(ms.sensors()[0].world_transform().matrix),
                               s.sensor.to_world, atol=1e-6)
    rng = np.random.default_rng(1)
    origin = s.sensor.to_world[:3, 3]
    dirs = rng.normal(size=(300, 3)) * [0.4, 0.6, 0.3] + [0, 0.3, -1]
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t, idx = first_hits(np.tile(origin, (len(dirs), 1)), dirs, s.triangles)
    normals = tri_normals(s.triangles)
    for d, ti, i in zip(dirs, t, idx):
        si = ms.ray_intersect(ray(mi, origin, d))
        assert bool(si.is_valid()) == (i >= 0)
        if i >= 0:
            assert ti == pytest.approx(float(si.t), rel=1e-4)
            np.testing.assert_allclose(normals[i], np.array(si.sh_frame.n), atol=1e-4)
    total = sum(sh.surface_area() for sh in ms.shapes())
    assert 0.5 * np.linalg.norm(np.cross(s.triangles[:, 1] - s.triangles[:, 0],
                                         s.triangles[:, 2] - s.triangles[:, 0]),
                                axis=1).sum() == pytest.approx(float(total), rel=1e-5)


# ------------------------------------------------------------------------------ transforms

def test_translate_then_rotate_composes_in_mitsuba_order():
    s = parse('<shape type="rectangle"><transform name="to_world">'
              '<translate x="1"/><rotate y="1" angle="90"/></transform></shape>')
    # Translate first: the local origin goes to (1, 0, 0); then 90 degrees about +y takes
    # +x to -z. The rectangle's centre is the mean of its first triangle's hypotenuse.
    centre = 0.5 * (s.triangles[0, 0] + s.triangles[0, 2])
    np.testing.assert_allclose(centre, [0, 0, -1], atol=1e-12)


@pytest.mark.parametrize("ops", [
    '<lookat origin="1 2 3" target="0 0.5 -1" up="0 1 0"/>',
    '<lookat origin="0 0 0" target="0 0 1"/>',
    '<lookat origin="0 0 0" target="1 -2 -3"/>',
    '<rotate x="1" y="2" z="-0.5" angle="33"/>',
    '<scale value="2"/><scale x="-1" z="3"/>',
    '<translate value="1 2 3"/><rotate value="0 0 1" angle="-45"/><scale value="1 2 3"/>',
    '<matrix value="1 2 3 4 5 6 7 8 10"/><translate y="-2"/>',
    '<matrix value="0 1 0 1  0 0 1 2  1 0 0 3  0 0 0 1"/><lookat origin="0 1 3" '
    'target="0 1 0" up="0 1 0"/>',
])
def test_xml_transforms_equal_mitsubas(mi, ops):
    text = f'<transform name="to_world">{ops}</transform>'
    ours = parse(f'<shape type="rectangle">{text}</shape><emitter type="point">{text}'
                 '</emitter>')
    shape = mi.load_string(f'<shape type="rectangle" version="3.0.0">{text}</shape>')
    m = np.array(mi.traverse(shape)["to_world"].matrix)
    # The rectangle's vertices are the images of its local corners (in some order, as a
    # mirroring transform reverses the winding), and the point light sits at the image
    # of the origin.
    local = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    want = local @ m[:3, :3].T + m[:3, 3]
    dist = np.linalg.norm(ours.triangles.reshape(-1, 1, 3) - want[None], axis=2)
    assert dist.min(axis=0).max() < 1e-5 and dist.min(axis=1).max() < 1e-5
    np.testing.assert_allclose(ours.lights.p[0], m[:3, 3], atol=1e-5)


def test_transform_helpers_equal_mitsubas(mi):
    T = mi.ScalarTransform4f
    cases = [
        (tf.lookat([1, 2, 3], [0, 0.5, -1], [0, 1, 0]),
         T().look_at(origin=[1, 2, 3], target=[0, 0.5, -1], up=[0, 1, 0])),
        (tf.rotate([1, 2, -0.5], 33.0), T().rotate(axis=[1, 2, -0.5], angle=33.0)),
        (tf.scale([2, -1, 3]), T().scale([2, -1, 3])),
        (tf.scale(4.0), T().scale(4.0)),
        (tf.translate([1, -2, 3]), T().translate([1, -2, 3])),
    ]
    for ours, theirs in cases:
        np.testing.assert_allclose(ours, np.array(theirs.matrix), atol=1e-6)


def test_transform_helpers_apply():
    m = tf.translate([1, 2, 3]) @ tf.scale([2, -1, 1])
    np.testing.assert_allclose(tf.transform_points(m, [[1, 1, 1]]), [[3, 1, 4]])
    np.testing.assert_allclose(tf.transform_vectors(m, [1, 1, 1]), [2, -1, 1])
    # Normals use the inverse transpose: a plane x = y stays perpendicular to its normal.
    n = tf.transform_normals(m, [1, -1, 0])
    np.testing.assert_allclose(np.dot(n, tf.transform_vectors(m, [1, 1, 0])), 0, atol=1e-12)
    np.testing.assert_allclose(tf.matrix(range(9))[:3, :3], np.arange(9).reshape(3, 3))
    for bad in (lambda: tf.rotate([0, 0, 0], 10), lambda: tf.lookat([1, 1, 1], [1, 1, 1]),
                lambda: tf.lookat([0, 0, 0], [0, 1, 0], [0, 2, 0]),
                lambda: tf.matrix([1] * 16), lambda: tf.matrix([1] * 5)):
        with pytest.raises(ValueError):
            bad()


# ------------------------------------------------------------------------------ meshes

def test_obj_round_trip(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text("# comment\nmtllib x.mtl\no thing\n"
                    "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
                    "vt 0 0\nvn 0 0 1\n"
                    "f 1/1/1 2/1/1 3/1/1 4/1/1\n"     # a quad: two fan triangles
                    "v 0 0 1\nv 1 0 1\nv 0 1 1\n"
                    "f -3//1 -2//1 -1//1\n"            # relative indices
                    "usemtl a\ns off\nf 5/1 6/1 7/1\n")
    tris = load_obj(path)
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]],
                 float)
    np.testing.assert_array_equal(tris, v[[[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 5, 6]]])
    assert tris.dtype == np.float64


@pytest.mark.parametrize("text, line", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", 4),
    ("v 0 0 0\nf 1 -2 1\n", 2),
    ("v 0 0 0\nv 0 0\n", 2),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2 x\n", 5),
    ("v 0 0 0\nv 1 0 0\nf 1 2\n", 3),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", 4),
])
def test_obj_errors_name_the_line(tmp_path, text, line):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(SceneError) as e:
        load_obj(path)
    assert e.value.path == str(path) and e.value.line == line


def write_ply(path, fmt, verts, faces, count="uchar", index="int", name="vertex_indices",
              extra=True):
    """A PLY with double x, y, z (plus a float nx and a face uchar flag when `extra`)."""
    head = ["ply", f"format {fmt} 1.0", "comment made by a test",
            f"element vertex {len(verts)}", "property double x", "property double y",
            "property double z"] + (["property float nx"] if extra else []) + [
            f"element face {len(faces)}", f"property list {count} {index} {name}"] + (
            ["property uchar flag"] if extra else []) + ["end_header"]
    body = b""
    if fmt == "ascii":
        lines = [" ".join(map(str, list(v) + ([0.5] if extra else []))) for v in verts]
        lines += [" ".join(map(str, [len(f), *f] + ([7] if extra else []))) for f in faces]
        body = ("\n".join(lines) + "\n").encode()
    else:
        e = "<" if fmt == "binary_little_endian" else ">"
        c, i = {"uchar": "B", "int": "i"}[count], {"int": "i", "uint": "I"}[index]
        for v in verts:
            body += struct.pack(e + "ddd" + ("f" if extra else ""), *v, *([0.5] if extra else []))
        for f in faces:
            body += struct.pack(f"{e}{c}{len(f)}{i}" + ("B" if extra else ""), len(f), *f,
                                *([7] if extra else []))
    path.write_bytes(("\n".join(head) + "\n").encode() + body)


PLY_VERTS = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.0), (0.0, 1.0, 0.0), (0.5, 0.5, 2.0)]


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("faces", [
    [(0, 1, 2), (0, 2, 3), (1, 2, 4)],       # all triangles: the fixed-layout fast path
    [(0, 1, 2, 3), (1, 2, 4)],                # a quad and a triangle: the row-by-row walk
    [(0, 1, 2, 3)],                           # all quads: fixed layout of another length
])
@pytest.mark.parametrize("kinds", [("uchar", "int", "vertex_indices", True),
                                   ("int", "uint", "vertex_index", False)])
def test_ply_round_trip(tmp_path, fmt, faces, kinds):
    count, index, name, extra = kinds
    path = tmp_path / "m.ply"
    write_ply(path, fmt, PLY_VERTS, faces, count, index, name, extra)
    v = np.array(PLY_VERTS)
    fan = [(f[0], f[k], f[k + 1]) for f in faces for k in range(1, len(f) - 1)]
    np.testing.assert_array_equal(load_ply(path), v[np.array(fan)])


@pytest.mark.parametrize("faces", [[(0, 1, 2), (0, 2, 3), (1, 2, 4)], [(0, 1, 2, 3), (1, 2, 3, 4)]])
@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_ply_binary_faces_of_one_length_are_read_in_one_piece(tmp_path, monkeypatch, fmt, faces):
    """Triangle and quad meshes are memory-mapped, never read row by row (the row reader is
    tens of times slower); the row reader is what reads mixed faces."""
    import plyfile

    path = tmp_path / "m.ply"
    write_ply(path, fmt, PLY_VERTS, faces)
    expected = load_ply(path)
    rows = []
    real = plyfile.PlyElement._read_bin
    monkeypatch.setattr(plyfile.PlyElement, "_read_bin",
                        lambda self, *a: rows.append(self.name) or real(self, *a))
    np.testing.assert_array_equal(load_ply(path), expected)
    assert "face" not in rows and expected.shape[0] == sum(len(f) - 2 for f in faces)
    write_ply(path, fmt, PLY_VERTS, [(0, 1, 2), (0, 1, 2, 3)])
    load_ply(path)
    assert "face" in rows


def test_ply_binary_float_vertices_and_other_elements(tmp_path):
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
            "property float y\nproperty float z\nelement edge 1\nproperty int a\n"
            "property int b\nelement face 1\nproperty list uchar uint vertex_indices\n"
            "end_header\n").encode()
    body = np.array([0, 0, 0, 1, 0, 0, 0, 1, 0], "<f4").tobytes() + struct.pack("<ii", 0, 1)
    body += struct.pack("<B3I", 3, 0, 1, 2)
    path = tmp_path / "f.ply"
    path.write_bytes(head + body)
    np.testing.assert_array_equal(load_ply(path), [[[0, 0, 0], [1, 0, 0], [0, 1, 0]]])


@pytest.mark.parametrize("mutate", [
    lambda d: d[:-3],                                     # truncated body
    lambda d: d.replace(b"vertex_indices", b"other"),     # no face index list
    lambda d: d.replace(b"format binary_little_endian", b"format utf8"),
    lambda d: d.replace(b"end_header", b"end_heder"),
    lambda d: d.replace(b"element face 2", b"element face 99"),
])
def test_ply_errors(tmp_path, mutate):
    path = tmp_path / "m.ply"
    write_ply(path, "binary_little_endian", PLY_VERTS, [(0, 1, 2), (0, 2, 3)])
    path.write_bytes(mutate(path.read_bytes()))
    with pytest.raises(SceneError) as e:
        load_ply(path)
    assert e.value.path == str(path) and "\n" not in str(e.value)


def test_ply_index_out_of_range(tmp_path):
    path = tmp_path / "m.ply"
    write_ply(path, "ascii", PLY_VERTS, [(0, 1, 9)])
    with pytest.raises(SceneError, match="does not exist"):
        load_ply(path)


def test_mesh_shapes_in_a_scene(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "t.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"
                                               "f 1 2 3\nf 2 4 3\n")
    write_ply(tmp_path / "meshes" / "q.ply", "binary_little_endian", PLY_VERTS,
              [(0, 1, 2, 3)])
    (tmp_path / "s.xml").write_text(xml(
        '<shape type="obj"><string name="filename" value="meshes/t.obj"/>'
        '<boolean name="face_normals" value="true"/>'
        '<transform name="to_world"><translate z="5"/></transform>'
        '<emitter type="area"><rgb name="radiance" value="1, 2, 3"/></emitter></shape>\n'
        '<shape type="ply"><string name="filename" value="meshes/q.ply"/>'
        '<boolean name="flip_normals" value="true"/></shape>'))
    s = load_scene(tmp_path / "s.xml")
    assert s.num_triangles == 4 and len(s.lights) == 2
    assert (s.lights.type == LIGHT_TRIANGLE).all()
    np.testing.assert_array_equal(s.tri_light, [0, 1, -1, -1])
    np.testing.assert_allclose(s.lights.p, [[0, 0, 5], [1, 0, 5]])
    np.testing.assert_allclose(s.lights.e1, [[1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(s.lights.e2, [[0, 1, 0], [-1, 1, 0]])
    np.testing.assert_allclose(s.lights.area, [0.5, 0.5])
    np.testing.assert_allclose(s.lights.emission, [[1, 2, 3]] * 2)
    np.testing.assert_allclose(tri_normals(s.triangles), [[0, 0, 1]] * 2 + [[0, 0, -1]] * 2)
    assert s.tri_material.tolist() == [0] * 4   # one shared default material
    assert len(s.materials) == 1 and s.materials[0].reflectance.tolist() == [0.5] * 3


# ------------------------------------------------------------------------------ orientation

@pytest.mark.parametrize("scale, factors", [('x="-1"', [-1, 1, 1]), ('z="-1"', [1, 1, -1]),
                                           ('y="-2"', [1, -2, 1]), ('y="3"', [1, 3, 1])])
def test_mirrored_rectangle_keeps_the_inverse_transpose_normal(scale, factors):
    ops = f'<transform name="to_world"><scale {scale}/><rotate x="1" angle="30"/></transform>'
    m = tf.rotate([1, 0, 0], 30) @ tf.scale(factors)
    n = tf.transform_normals(m, [0, 0, 1])
    n /= np.linalg.norm(n)
    s = parse(f'<shape type="rectangle">{ops}<emitter type="area"/></shape>')
    np.testing.assert_allclose(tri_normals(s.triangles), [n, n], atol=1e-12)
    np.testing.assert_allclose(s.lights.normal, [n], atol=1e-12)
    np.testing.assert_allclose(s.lights.area, [4 * abs(np.prod(factors[:2]))])
    s = parse(f'<shape type="rectangle">{ops}<boolean name="flip_normals" value="true"/>'
              '<emitter type="area"/></shape>')
    np.testing.assert_allclose(tri_normals(s.triangles), [-n, -n], atol=1e-12)
    np.testing.assert_allclose(s.lights.normal, [-n], atol=1e-12)


@pytest.mark.parametrize("ops, area", [
    ('<scale value="0.5"/><translate value="1 2 3"/>', 6.0),
    ('<scale x="-1" y="2"/><rotate y="1" angle="20"/><translate value="1 2 3"/>', 40.0),
])
def test_cube_emitter_has_six_outward_lights(ops, area):
    s = parse(f'<shape type="cube"><transform name="to_world">{ops}</transform>'
              '<emitter type="area"><rgb name="radiance" value="2"/></emitter></shape>')
    assert s.num_triangles == 12 and len(s.lights) == 6
    assert (s.lights.type == LIGHT_PARALLELOGRAM).all()
    np.testing.assert_array_equal(np.sort(s.tri_light), np.repeat(np.arange(6), 2))
    centre = s.triangles.reshape(-1, 3).mean(axis=0)
    face_centre = s.lights.p + 0.5 * (s.lights.e1 + s.lights.e2)
    assert (np.einsum("ij,ij->i", s.lights.normal, face_centre - centre) > 0).all()
    np.testing.assert_allclose(tri_normals(s.triangles), s.lights.normal[s.tri_light],
                               atol=1e-12)
    assert s.lights.area.sum() == pytest.approx(area)


def test_shape_normals_match_mitsubas_shading_normals(mi, tmp_path):
    (tmp_path / "t.obj").write_text("v -1 -1 0\nv 1 -1 0\nv 0 1 0\nf 1 2 3\n")
    shapes = [
        ('rectangle', '<scale x="-1"/><rotate x="1" angle="25"/>', False),
        ('rectangle', '<scale z="-1"/><rotate y="1" angle="-40"/>', True),
        ('cube', '<scale x="-1" y="0.5"/><rotate z="1" angle="10"/>', False),
        # A non-unit axis: Mitsuba does not normalise it (a sheared cube), nor does this.
        ('cube', '<rotate value="1 1 0" angle="30"/>', True),
        ('obj', '<scale x="-1"/><rotate x="1" angle="15"/>', False),
        ('obj', '<rotate x="1" angle="15"/>', True),
    ]
    rng = np.random.default_rng(3)
    for kind, ops, flip in shapes:
        fn = '<string name="filename" value="t.obj"/><boolean name="face_normals" ' \
             'value="true"/>' if kind == "obj" else ""
        body = (f'<shape type="{kind}">{fn}<transform name="to_world">{ops}</transform>'
                f'<boolean name="flip_normals" value="{str(flip).lower()}"/></shape>')
        ours = parse_scene_string(xml(body), base_dir=str(tmp_path))
        theirs = mi.load_string(xml(body).replace('value="t.obj"',
                                                  f'value="{tmp_path / "t.obj"}"'))
        normals = tri_normals(ours.triangles)
        origins = rng.normal(size=(80, 3)) * 0.3 + [0, 0, 6]
        origins[40:] *= -1
        targets = rng.uniform([-0.3, -0.5, 0], [0.3, 0.3, 0], size=(80, 3))
        dirs = targets - origins
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        t, idx = first_hits(origins, dirs, ours.triangles)
        for o, d, ti, i in zip(origins, dirs, t, idx):
            si = theirs.ray_intersect(ray(mi, o, d))
            assert bool(si.is_valid()) == (i >= 0), (kind, ops)
            if i >= 0:
                assert ti == pytest.approx(float(si.t), rel=1e-4)
                np.testing.assert_allclose(normals[i], np.array(si.sh_frame.n), atol=1e-4,
                                           err_msg=f"{kind} {ops} flip={flip}")


def test_degenerate_triangles_are_dropped_and_counted(tmp_path):
    (tmp_path / "d.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nv nan 0 0\n"
                                    "f 1 2 3\nf 1 2 4\nf 1 2 5\n")
    s = parse_scene_string(xml(
        '<shape type="obj"><string name="filename" value="d.obj"/>'
        '<emitter type="area"/></shape>\n'
        '<shape type="rectangle"><transform name="to_world"><scale y="0"/></transform>'
        '<emitter type="area"/></shape>'), base_dir=str(tmp_path))
    assert s.num_triangles == 1 and s.skipped_degenerate == 4
    assert len(s.lights) == 1 and s.tri_light.tolist() == [0]


# ------------------------------------------------------------------------------ contents

def test_defaults_of_an_almost_empty_scene():
    s = parse_scene_string('<scene version="3.0.0"><sensor type="perspective">'
                           '<float name="fov" value="45"/></sensor></scene>')
    assert s.integrator == "direct" and s.num_triangles == 0 and len(s.lights) == 0
    assert (s.sensor.width, s.sensor.height, s.sensor.spp) == (768, 576, 4)
    assert s.sensor.fov_axis == "x"
    np.testing.assert_array_equal(s.sensor.to_world, np.eye(4))
    assert s.path == "<string>"


def test_integrators():
    s = parse('<integrator type="path"><integer name="max_depth" value="5"/>'
              '<integer name="rr_depth" value="3"/><boolean name="hide_emitters" value="TRUE"/>'
              '</integrator>')
    assert (s.integrator, s.max_depth, s.hide_emitters) == ("path", 5, True)
    s = parse('<integrator type="path"/>')
    assert (s.integrator, s.max_depth, s.hide_emitters) == ("path", -1, False)
    s = parse('<integrator type="direct"><boolean name="hide_emitters" value="true"/>'
              '</integrator>')
    assert (s.integrator, s.hide_emitters) == ("direct", True)


def test_sensor_sampler_and_film():
    s = parse_scene_string(xml("", sensor=(
        '<sensor type="perspective"><float name="fov" value="30"/>'
        '<string name="fov_axis" value="diagonal"/><float name="near_clip" value="0.01"/>'
        '<float name="far_clip" value="100"/>'
        '<sampler type="independent"><integer name="sample_count" value="16"/>'
        '<integer name="seed" value="7"/></sampler>'
        '<film type="hdrfilm"><integer name="width" value="32"/>'
        '<integer name="height" value="24"/><rfilter type="box"/></film></sensor>')))
    assert (s.sensor.fov, s.sensor.fov_axis, s.sensor.width, s.sensor.height,
            s.sensor.spp) == (30.0, "diagonal", 32, 24, 16)


def test_materials_refs_and_twosided():
    s = parse('<shape type="rectangle"><ref id="later"/></shape>\n'
              '<bsdf type="twosided" id="later"><bsdf type="diffuse">'
              '<rgb name="reflectance" value="0.2"/></bsdf></bsdf>\n'
              '<shape type="cube"><bsdf type="diffuse"><float name="reflectance" value="1"/>'
              '</bsdf></shape>\n<shape type="rectangle"/>\n<shape type="rectangle"/>')
    assert [m.name for m in s.materials] == ["later", None, None]
    assert s.materials[0].twosided and s.materials[0].reflectance.tolist() == [0.2] * 3
    assert not s.materials[1].twosided and s.materials[1].reflectance.tolist() == [1.0] * 3
    assert s.materials[2].reflectance.tolist() == [0.5] * 3
    assert s.tri_material.tolist() == [0] * 2 + [1] * 12 + [2] * 4


def test_point_emitters():
    s = parse('<emitter type="point"><point name="position" x="1" y="2" z="3"/>'
              '<rgb name="intensity" value="4 5 6"/></emitter>\n'
              '<emitter type="point"><transform name="to_world"><translate value="7 8 9"/>'
              '</transform></emitter>\n<emitter type="point"/>')
    assert (s.lights.type == LIGHT_POINT).all()
    np.testing.assert_array_equal(s.lights.p, [[1, 2, 3], [7, 8, 9], [0, 0, 0]])
    np.testing.assert_array_equal(s.lights.e1, np.zeros((3, 3)))
    np.testing.assert_array_equal(s.lights.e2, np.zeros((3, 3)))
    np.testing.assert_array_equal(s.lights.emission, [[4, 5, 6], [1, 1, 1], [1, 1, 1]])
    np.testing.assert_array_equal(s.lights.area, [0, 0, 0])


def test_zero_radiance_is_still_a_light():
    s = parse('<shape type="rectangle"><emitter type="area">'
              '<rgb name="radiance" value="0"/></emitter></shape>')
    assert len(s.lights) == 1 and s.lights.emission.tolist() == [[0, 0, 0]]


def test_defaults_and_defines(tmp_path):
    text = ('<scene version="3.0.0">\n<default name="spp" value="8"/>\n'
            '<default name="w" value="$h"/>\n<default name="h" value="20"/>\n'
            '<sensor type="perspective"><float name="fov" value="40"/>'
            '<sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>'
            '<film type="hdrfilm"><integer name="width" value="$w"/>'
            '<integer name="height" value="$h"/></film></sensor>\n'
            r'<shape type="obj"><string name="filename" value="\$odd.obj"/></shape>'
            '\n</scene>\n')
    (tmp_path / "$odd.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s.xml").write_text(text)
    # $h is used by a default before <default name="h"> declares it: only a caller's
    # define can supply it.
    with pytest.raises(SceneError, match=r"undefined parameter \$h") as e:
        load_scene(tmp_path / "s.xml")
    assert e.value.line == 3
    s = load_scene(tmp_path / "s.xml", defines={"h": "10"})
    assert (s.sensor.spp, s.sensor.width, s.sensor.height) == (8, 10, 10)
    assert s.num_triangles == 1
    s = load_scene(tmp_path / "s.xml", defines={"h": "12", "spp": "2"})
    assert (s.sensor.spp, s.sensor.width, s.sensor.height) == (2, 12, 12)


# ------------------------------------------------------------------------------ errors

BAD = [
    # (body, the text on the line the error must name, a fragment of the message)
    ('<shape type="sphere">\n<float name="radius" value="1"/></shape>', '"sphere"',
     "unsupported <shape> type 'sphere'"),
    ('<shape type="rectangle">\n<float name="radius" value="1"/>\n</shape>', "radius",
     "unknown parameter 'radius' of <shape type='rectangle'>"),
    ('<shape type="rectangle">\n<boolean name="flip_normals" value="$flip"/></shape>',
     "$flip", "undefined parameter $flip"),
    ('<shape type="rectangle">\n<ref id="nope"/>\n</shape>', "nope",
     "unknown bsdf id 'nope'"),
    ('<shape type="obj">\n<string name="filename" value="missing.obj"/>\n</shape>',
     '<shape type="obj">', "'missing.obj'"),
    ('<shape type="rectangle">\n<emitter type="area">\n<rgb name="radiance" value="1 nan 1"/>'
     '\n</emitter></shape>', "radiance", "'radiance' of <emitter type='area'>: 'nan' is not"),
    ('<shape type="rectangle">\n<emitter type="area">\n<rgb name="radiance" value="1e999"/>'
     '\n</emitter></shape>', "radiance", "not a finite number"),
    ('<bsdf type="diffuse">\n<rgb name="reflectance" value="0.5 -0.1 0.5"/>\n</bsdf>',
     "reflectance", "'reflectance' of <bsdf type='diffuse'> must not be negative"),
    ('<bsdf type="diffuse">\n<rgb name="reflectance" value="1.2"/>\n</bsdf>',
     "reflectance", "must be at most 1"),
    ('<emitter type="point">\n<rgb name="intensity" value="-1"/>\n</emitter>', "intensity",
     "'intensity' of <emitter type='point'> must not be negative"),
    ('<shape type="rectangle">\n<float name="x" value="1">\n</shape>', "</shape>",
     "malformed XML: mismatched tag"),
    ('<shape type="rectangle" a="1" a="2"/>', 'a="1"', "malformed XML: duplicate attribute"),
    ('<shape type="rectangle">&undefined;</shape>', "&undefined;", "malformed XML"),
    ('<include filename="other.xml"/>', "include", "unsupported element <include>"),
    ('<emitter type="envmap"/>', "envmap", "unsupported <emitter> type 'envmap'"),
    ('<emitter type="area"/>', '"area"', "must be inside a <shape>"),
    ('<shape type="rectangle">\n<emitter type="point"/></shape>', '"point"',
     "unsupported <emitter> type 'point' inside a <shape>"),
    ('<bsdf type="twosided">\n<bsdf type="conductor"/></bsdf>', "conductor",
     "unsupported <bsdf> type 'conductor'"),
    ('<bsdf type="diffuse">\n<spectrum name="reflectance" value="0.5"/></bsdf>', "spectrum",
     "unsupported element <spectrum>"),
    ('<integrator type="direct">\n<integer name="emitter_samples" value="4"/></integrator>',
     "emitter_samples", "unsupported parameter 'emitter_samples'"),
    ('<integrator type="path">\n<integer name="max_depth" value="-2"/></integrator>',
     '"path"', "max_depth"),
    ('<integrator type="volpath"/>', "volpath", "unsupported <integrator> type 'volpath'"),
    ('<bsdf type="diffuse" id="a"/>\n<bsdf type="diffuse" id="a"/>', 'id="a"/>\n</scene>',
     "duplicate bsdf id 'a'"),
    ('<shape type="rectangle">\n<transform name="to_world">\n<rotate angle="10"/>'
     '</transform></shape>', "rotate", "rotation axis"),
    ('<shape type="rectangle">\n<transform name="to_world">\n<skew value="1"/>'
     '</transform></shape>', "skew", "unsupported element <skew> in <transform>"),
    ('<shape type="rectangle">\n<transform name="to_world">\n<matrix value="1 2 3"/>'
     '</transform></shape>', "matrix", "9 or 16"),
    ('<shape type="rectangle">\n<transform name="to_world">\n<scale value="1e300"/>\n'
     '<scale value="1e300"/></transform></shape>', '<scale value="1e300"/></transform>',
     "overflows"),
    ('<shape type="rectangle">\n<boolean name="flip_normals" value="yes"/></shape>', "yes",
     "not true or false"),
    ('<shape type="rectangle">\n<string name="flip_normals" value="true"/></shape>', "true",
     "must be <boolean>, not <string>"),
    ('<shape type="rectangle" colour="red"/>', "colour", "unexpected attribute 'colour'"),
    ('<shape type="rectangle">\n<rgb name="a" value="1"/>\n<rgb name="a" value="1"/>'
     '</shape>', '<rgb name="a" value="1"/></shape>', "duplicate parameter 'a'"),
    ('<shape type="rectangle">\n<emitter type="area"/>\n<emitter type="area"/></shape>',
     '<emitter type="area"/></shape>', "more than one emitter"),
    ('<sensor type="perspective"><float name="fov" value="40"/></sensor>',
     "<sensor", "more than one <sensor>"),
    ('<shape type="rectangle">\n<float name="flip_normals" value="1"><float/></float>'
     '</shape>', "flip_normals", "cannot contain <float>"),
]


def error_of(tmp_path, text: str) -> SceneError:
    path = tmp_path / "bad.xml"
    path.write_text(text)
    with pytest.raises(SceneError) as e:
        load_scene(path)
    err = e.value
    assert err.path == str(path)
    assert "\n" not in str(err)
    assert str(err).startswith(f"{path}:{err.line}: ")
    return err


def line_of(text: str, needle: str, after: int = 0) -> int:
    """The line of the first `needle` in `text` at or after offset `after`."""
    return text[:text.index(needle, after)].count("\n") + 1


@pytest.mark.parametrize("body, needle, message", BAD)
def test_errors_name_file_and_line(tmp_path, body, needle, message):
    text = xml(body)
    err = error_of(tmp_path, text)
    assert message in err.message
    assert err.line == line_of(text, needle, after=text.index("</sensor>"))


@pytest.mark.parametrize("sensor, needle, message", [
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<film type="hdrfilm"><integer name="width" value="100000"/>'
     '<integer name="height" value="100000"/></film></sensor>', "<film",
     "100000x100000"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<film type="hdrfilm"><integer name="width" value="0"/></film></sensor>', "<film",
     "0x576"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<sampler type="independent"><integer name="sample_count" value="0"/></sampler>'
     '</sensor>', "<sampler", "sample_count 0"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<sampler type="independent"><integer name="sample_count" value="16777217"/></sampler>'
     '</sensor>', "<sampler", "sample_count 16777217"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<sampler type="independent"><integer name="sample_count" value="4.5"/></sampler>'
     '</sensor>', "<sampler", "not an integer"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<sampler type="stratified"/></sensor>', "<sampler", "unsupported <sampler> type"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n<film type="hdrfilm">'
     '<rfilter type="gaussian"/></film></sensor>', "<film", "unsupported <rfilter> type"),
    ('<sensor type="perspective">\n</sensor>', "<sensor", "missing parameter 'fov'"),
    ('<sensor type="perspective">\n<float name="fov" value="180"/></sensor>', "<sensor",
     "(0, 180)"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<string name="fov_axis" value="z"/></sensor>', "<sensor", "fov_axis"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<float name="focal_length" value="50"/></sensor>', "focal_length",
     "unsupported parameter 'focal_length'"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<transform name="to_world"><scale value="2"/></transform></sensor>', "<sensor",
     "without scale"),
    ('<sensor type="perspective">\n<float name="fov" value="40"/>\n'
     '<transform name="to_world">\n<lookat origin="1 1 1" target="1 1 1"/></transform>'
     '</sensor>', "<lookat", "distinct"),
    ('<sensor type="thinlens"><float name="fov" value="40"/></sensor>', "<sensor",
     "unsupported <sensor> type 'thinlens'"),
])
def test_sensor_errors(tmp_path, sensor, needle, message):
    text = xml("", sensor=sensor)
    err = error_of(tmp_path, text)
    assert message in err.message and err.line == line_of(text, needle)


@pytest.mark.parametrize("text, line, message", [
    ('<scene version="3.0.0">\n<shape type="rectangle"/>\n</scene>', 1, "no <sensor>"),
    ('<scene>\n</scene>', 1, "needs attribute 'version'"),
    ('<scene version="three">\n</scene>', 1, "not a version number"),
    ('<shape type="rectangle"/>', 1, "root element must be <scene>"),
    ('', 1, "malformed XML: no element found"),
    ('<scene version="3.0.0">\n\n<shape', 3, "malformed XML"),
    ('<!DOCTYPE scene [\n<!ENTITY a "aaaaaaaaaa">\n]>\n<scene version="3.0.0"/>', 2,
     "entity declarations are not allowed"),
    ('<?xml version="1.0"?>\n<!DOCTYPE lolz [\n<!ENTITY lol "lol">\n'
     '<!ENTITY lol1 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">\n]>\n'
     '<scene version="3.0.0">&lol1;</scene>', 3, "entity declarations are not allowed"),
    ('<!DOCTYPE scene [<!ENTITY ext SYSTEM "file:///etc/passwd">]>\n'
     '<scene version="3.0.0">&ext;</scene>', 1, "entity declarations are not allowed"),
    ('<!DOCTYPE scene SYSTEM "http://example.com/x.dtd">\n<scene version="3.0.0">\n'
     '<shape type="rectangle">&ext;</shape></scene>', 3, "undefined entity &ext;"),
    ('<?xml version="1.0" encoding="shift_jis"?>\n<scene version="3.0.0"/>', 1,
     "malformed XML"),
])
def test_document_errors(tmp_path, text, line, message):
    err = error_of(tmp_path, text)
    assert message in err.message and err.line == line


def test_unreadable_scene_file(tmp_path):
    with pytest.raises(SceneError) as e:
        load_scene(tmp_path / "absent.xml")
    assert e.value.path == str(tmp_path / "absent.xml") and "\n" not in str(e.value)


# ------------------------------------------------------------------------------ fuzzing

_CORNELL_BYTES = CORNELL.read_bytes()
_BYTES = st.one_of(st.sampled_from(list(b'<>/"=$&;!?- .,0123456789eaxyzn\n')),
                   st.integers(0, 255))


@settings(max_examples=200, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(["delete", "insert", "replace"]),
                          st.integers(0, 2 ** 20), _BYTES), min_size=1, max_size=4))
def test_mutated_cornell_loads_or_raises_scene_error(edits):
    data = bytearray(_CORNELL_BYTES)
    for op, where, byte in edits:
        i = where % (len(data) + (op == "insert"))
        if op == "delete":
            del data[i]
        elif op == "insert":
            data.insert(i, byte)
        else:
            data[i] = byte
    try:
        s = parse_scene_string(bytes(data), path="fuzz.xml", base_dir=str(CORNELL.parent))
    except SceneError as e:
        assert "\n" not in str(e) and str(e).startswith("fuzz.xml")
    else:
        assert s.triangles.shape[1:] == (3, 3) and s.sensor is not None
        assert len(s.tri_light) == len(s.tri_material) == s.num_triangles
