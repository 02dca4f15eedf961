"""Memory limits: estimates of what a scene and a pass need,
refusals before allocating, and the device's out-of-memory errors as one-line errors."""

import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from manylights.renderer import memory

from manylights.scene import meshes
from manylights.errors import ManylightsError, SceneError
from manylights.scene.model import LIGHT_TRIANGLE, Lights, Material, Scene, Sensor

ROOT = Path(__file__).resolve().parents[2]


def random_scene(num_triangles: int, num_lights: int) -> Scene:
    """num_triangles small random triangles, the first num_lights of them emissive."""
    rng = np.random.default_rng(1)
    tris = rng.random((num_triangles, 1, 3)) * 10 + rng.normal(0, 0.05, (num_triangles, 3, 3))
    lt = tris[:num_lights]
    lights = Lights(type=np.full(num_lights, LIGHT_TRIANGLE, np.int32), p=lt[:, 0].copy(),
                    e1=lt[:, 1] - lt[:, 0], e2=lt[:, 2] - lt[:, 0],
                    emission=np.ones((num_lights, 3)))
    tri_light = np.full(num_triangles, -1, np.int32)
    tri_light[:num_lights] = np.arange(num_lights)
    sensor = Sensor(to_world=np.eye(4), fov=40.0, fov_axis="x", width=8, height=8, spp=1)
    return Scene(path=None, sensor=sensor, materials=[Material(reflectance=np.full(3, 0.5))],
                 triangles=tris, tri_material=np.zeros(num_triangles, np.int32),
                 tri_light=tri_light, lights=lights)


def test_estimates_within_2x_of_measured():
    from manylights.renderer.passes import DeviceScene
    T, N = 10_000, 2_000
    tracemalloc.start()
    try:
        scene = random_scene(T, N)
        ds = DeviceScene(scene)
        ds.ensure_structures(["alias", "tree"])
        _, host_peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    device = sum(b.size for k, b in ds.buffers.items())
    est = memory.estimate_scene_bytes(T, N, ("alias", "tree"))
    assert est["device"] / 2 <= device <= est["device"] * 2, (device, est)
    assert est["host"] / 2 <= host_peak <= est["host"] * 2, (host_peak, est)
    biggest = max(b.size for b in ds.buffers.values())
    assert est["device_largest"] / 2 <= biggest <= est["device_largest"] * 2


def test_check_scene_fits_refuses_1e10_triangles_on_the_device():
    from manylights.renderer.device import get_context
    ctx = get_context()[0]
    dev = ctx.devices[0]
    with pytest.raises(ManylightsError) as e:
        memory.check_scene_fits(10**10, 1000, ("alias", "tree"), dev)
    msg = str(e.value)
    need = memory.gib(memory.estimate_scene_bytes(10**10, 1000)["device"])
    assert f"about {need} GiB of device memory" in msg and "10000000000 triangles" in msg
    assert f"the device has {memory.gib(dev.global_mem_size)} GiB" in msg
    assert f"max single allocation {memory.gib(dev.max_mem_alloc_size)} GiB" in msg
    assert "\n" not in msg
    # A small scene fits, on the device and on this machine.
    memory.check_scene_fits(10**4, 100, ("alias", "tree"), dev)


def test_check_scene_fits_refuses_on_the_host():
    with pytest.raises(ManylightsError, match=r"about \d.* GiB of host memory .*"
                                              r"this machine has 1 GiB"):
        memory.check_scene_fits(10**7, 10, (), None, host_bytes=1 << 30)
    memory.check_scene_fits(10**5, 10, (), None, host_bytes=1 << 30)


def test_check_pass_fits():
    from manylights.renderer.device import get_context
    dev = get_context()[0].devices[0]
    with pytest.raises(ManylightsError, match="--pass-size") as e:
        memory.check_pass_fits(1 << 20, 1 << 20, dev)
    assert "12288 GiB output buffer" in str(e.value) and "device has" in str(e.value)
    assert memory.check_pass_fits(4, 256 * 256, dev) == 4 * 256 * 256 * 12 + 256 * 256 * 4


def write_huge_ply(path: Path, faces: int = 10**12):
    path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n"
                     b"property float x\nproperty float y\nproperty float z\n"
                     b"element face %d\nproperty list uchar int vertex_indices\nend_header\n"
                     % faces + bytes(36 + 13))


def test_ply_header_counts_refused_before_reading(tmp_path, monkeypatch):
    p = tmp_path / "huge.ply"
    write_huge_ply(p)

    def no_body(*_a, **_k):
        raise AssertionError("the body was read")
    monkeypatch.setattr(meshes.plyfile.PlyData, "read", no_body)
    monkeypatch.setattr(meshes, "_binary_columns", no_body)
    with pytest.raises(SceneError) as e:
        meshes.load_ply(p)
    assert e.value.path == str(p) and e.value.line == 7
    assert "1000000000000 faces" in str(e.value) and "GiB of host memory" in str(e.value)


def test_obj_file_size_bounds_it(tmp_path, monkeypatch):
    p = tmp_path / "m.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert meshes.load_obj(p).shape == (1, 3, 3)
    monkeypatch.setattr(memory, "host_memory_bytes", lambda: 100)
    with pytest.raises(SceneError, match=r"m\.obj: OBJ file of 32 bytes: loading it needs "
                                         r"about .* GiB of host memory"):
        meshes.load_obj(p)


PLY_HEADER_LINES = [b"ply", b"format binary_little_endian 1.0", b"element vertex 3",
                    b"property float x", b"property float y", b"property float z",
                    b"element face 1", b"property list uchar int vertex_indices", b"end_header"]
PLY_BODY = np.array([0, 0, 0, 1, 0, 0, 0, 1, 0], "<f4").tobytes() + b"\x03" + \
    np.array([0, 1, 2], "<i4").tobytes()


@pytest.mark.parametrize("newline", [b"\n", b"\r\n", b"\r"])
def test_ply_header_line_endings(tmp_path, newline):
    """A header of LF, CRLF or CR lines ends where its end_header line does (a binary body
    may begin with any byte)."""
    p = tmp_path / "m.ply"
    p.write_bytes(newline.join(PLY_HEADER_LINES) + newline + PLY_BODY)
    tris = meshes.load_ply(p)
    assert np.array_equal(tris, [[[0, 0, 0], [1, 0, 0], [0, 1, 0]]])


def test_ply_header_of_mixed_line_endings_is_one_line_error(tmp_path):
    p = tmp_path / "m.ply"
    p.write_bytes(b"\n".join(PLY_HEADER_LINES) + b"\r\n" + PLY_BODY)
    with pytest.raises(SceneError) as e:
        meshes.load_ply(p)
    assert e.value.path == str(p) and "PLY header" in str(e.value)
    assert "\n" not in str(e.value)


def test_cli_refuses_a_ply_claiming_1e12_faces(tmp_path):
    write_huge_ply(tmp_path / "huge.ply")
    scene = (ROOT / "scenes" / "cornell-1.xml").read_text().replace(
        "</scene>", '<shape type="ply"><string name="filename" value="huge.ply"/></shape>'
                    "</scene>")
    (tmp_path / "scene.xml").write_text(scene)
    r = subprocess.run([sys.executable, "-m", "manylights", "render", "scene.xml"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    msg = lines[0]
    assert msg.startswith("manylights: error:") and "huge.ply:7:" in msg, msg
    assert "1000000000000 faces" in msg and "GiB of host memory" in msg, msg
    assert sorted(q.name for q in tmp_path.iterdir()) == ["huge.ply", "scene.xml"]


def test_device_memory_errors_converts_oom():
    import pyopencl as cl
    with pytest.raises(ManylightsError) as e:
        with memory.device_memory_errors("uploading the scene"):
            raise cl.MemoryError("clCreateBuffer failed: MEM_OBJECT_ALLOCATION_FAILURE")
    msg = str(e.value)
    assert msg.startswith("out of device memory while uploading the scene")
    assert "--pass-size" in msg and "\n" not in msg
    rec = cl._cl._ErrorRecord(msg="OUT_OF_RESOURCES", code=cl.status_code.OUT_OF_RESOURCES,
                              routine="clEnqueueNDRangeKernel")
    with pytest.raises(ManylightsError, match="out of device memory while rendering"):
        with memory.device_memory_errors("rendering a pass"):
            raise cl.RuntimeError(rec)


def test_device_memory_errors_passes_others_through():
    import pyopencl as cl
    for exc in (ValueError("x"), cl.LogicError("clBuildProgram failed: INVALID_VALUE"),
                KeyboardInterrupt(), ManylightsError("y")):
        with pytest.raises(type(exc)) as e:
            with memory.device_memory_errors("rendering"):
                raise exc
        assert e.value is exc
    with memory.device_memory_errors("nothing"):
        pass


# --- the checks are wired into rendering -------------------------------------------------

def test_device_out_of_memory_while_uploading_is_a_clear_error(monkeypatch):
    import pyopencl as cl

    import manylights.renderer.passes as R

    def no_memory(*args, **kwargs):
        raise cl.MemoryError("clCreateBuffer failed: MEM_OBJECT_ALLOCATION_FAILURE")

    monkeypatch.setattr(cl, "Buffer", no_memory)
    with pytest.raises(ManylightsError, match="out of device memory while uploading the scene"):
        R.DeviceScene(random_scene(100, 10))


def test_an_oversized_pass_is_refused_before_allocating():
    import manylights.renderer.passes as R
    r = R.Renderer(random_scene(1000, 10), "uniform")
    with pytest.raises(ManylightsError, match="--pass-size"):
        r.run_pass(0, 0, 1 << 26)
    assert r.run_pass(0, 0, 2).samples.shape == (2, r.num_pixels, 3)


def test_a_scene_too_big_for_the_device_is_refused_before_the_bvh(monkeypatch):
    import manylights.renderer.passes as R
    s = random_scene(100, 10)
    monkeypatch.setattr(type(s), "num_triangles", property(lambda self: 10**10))
    with pytest.raises(ManylightsError, match="GiB of device memory"):
        R.DeviceScene(s)
