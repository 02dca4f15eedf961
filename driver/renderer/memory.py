"""How much memory a scene and a pass need, checked against the host and the device before
allocating, and the device's out-of-memory errors turned into one-line ManylightsErrors.

Device bytes are summed over the declared buffers: the scene's (scene_params.SCENE_BUFFERS)
and those of the light structures a render builds (lights.structures), each buffer's element
count for T triangles and N lights (Param.count) times its element's size. Host bytes
(measured with tracemalloc on 10^4 .. 10^5 random triangles / lights, numpy 2, rounded up):
the scene's float64 triangles (72 B) + material and light indices (8 B); the BVH build peaks
at about 1000 B a triangle (accel.bvh.BUILD_PEAK_BYTES_PER_TRIANGLE), the upload makes a
float64 and a float32 reordered copy (108 B); the lights are 100 B each on the host; each
light structure's build peaks at its declared host_peak_bytes.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

from manylights.accel.bvh import BUILD_PEAK_BYTES_PER_TRIANGLE
from manylights.errors import ManylightsError, SceneError
from manylights.lights.structures import get as get_structure
from manylights.renderer.scene_params import SCENE_BUFFERS

GiB = float(1 << 30)

# Host bytes.
HOST_TRIANGLE_BYTES = 72 + 8           # scene.triangles float64 + tri_material + tri_light
HOST_BVH_BUILD_PEAK_PER_TRIANGLE = BUILD_PEAK_BYTES_PER_TRIANGLE
HOST_UPLOAD_COPY_PER_TRIANGLE = 72 + 36
HOST_LIGHT_BYTES = 4 + 4 * 24          # type + p, e1, e2, emission (float64)
# Loading meshes (tracemalloc peaks of meshes.load_*, per declared element / file byte).
PLY_BYTES_PER_VERTEX = 48              # the x, y, z columns and their float64 stack
PLY_BYTES_PER_FACE = 112               # fan triangulation and the (T, 3, 3) float64 result
PLY_ASCII_BYTES_PER_VALUE = 8          # an ascii body is parsed into one float64 array
OBJ_BYTES_PER_FILE_BYTE = 12           # text, Python lists of vertices and indices, arrays


def gib(n: float) -> str:
    """n bytes in GiB, as a short number ('0.031', '1.5', '9313')."""
    g = n / GiB
    return f"{g:.3g}" if g < 1000 else f"{g:.0f}"


def host_memory_bytes() -> int | None:
    """This machine's physical memory in bytes (None if unknown). The total, not what is
    free now: a check against it refuses only what cannot fit at all."""
    try:
        n = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        if n > 0:
            return int(n)
    except (ValueError, OSError, AttributeError):
        pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def estimate_scene_bytes(num_triangles: int, num_lights: int,
                         structures=("alias", "tree")) -> dict:
    """Bytes a scene needs: {'device': total of its buffers, 'device_largest': its largest
    single buffer, 'host': peak on the host while building and uploading, and the parts:
    'device_parts', the scene's buffers by name and each structure's total}."""
    t, n = int(num_triangles), int(num_lights)
    dev = {p.name: p.estimate_bytes(t, n) for p in SCENE_BUFFERS if p.count is not None}
    largest = max(dev.values())
    host_build = HOST_BVH_BUILD_PEAK_PER_TRIANGLE * t + HOST_UPLOAD_COPY_PER_TRIANGLE * t
    for name in dict.fromkeys(structures or ()):
        s = get_structure(name)
        parts = s.device_bytes(t, n)
        dev[name] = sum(parts.values())
        largest = max(largest, *parts.values())
        host_build = max(host_build, s.host_peak_bytes(t, n))
    host = HOST_TRIANGLE_BYTES * t + HOST_LIGHT_BYTES * n + host_build
    return {"device": sum(dev.values()), "device_largest": largest, "host": host,
            "device_parts": dev}


def _device_limits(device):
    """(global_mem_size, max_mem_alloc_size) of a pyopencl Device or Context; None for None."""
    if device is None:
        return None
    if hasattr(device, "devices"):          # a Context
        device = device.devices[0]
    return int(device.global_mem_size), int(device.max_mem_alloc_size)


def check_scene_fits(num_triangles: int, num_lights: int, structures=("alias", "tree"),
                     device=None, host_bytes: int | None = None) -> dict:
    """Raise ManylightsError if the scene cannot fit in the device's memory (`device`: a
    pyopencl Device or Context; None skips that check) or in this machine's memory
    (`host_bytes`, default its physical memory). Returns the estimate."""
    est = estimate_scene_bytes(num_triangles, num_lights, structures)
    what = f"({int(num_triangles)} triangles, {int(num_lights)} lights)"
    limits = _device_limits(device)
    if limits is not None:
        total, single = limits
        if est["device"] > total or est["device_largest"] > single:
            raise ManylightsError(
                f"scene needs about {gib(est['device'])} GiB of device memory {what[:-1]}; "
                f"largest buffer {gib(est['device_largest'])} GiB); the device has "
                f"{gib(total)} GiB (max single allocation {gib(single)} GiB)")
    host = host_memory_bytes() if host_bytes is None else host_bytes
    if host is not None and est["host"] > host:
        raise ManylightsError(f"scene needs about {gib(est['host'])} GiB of host memory {what} "
                              f"to build its BVH and light structures; this machine has "
                              f"{gib(host)} GiB")
    return est


def pass_bytes(count: int, num_pixels: int, per_pixel_bytes: int = 4) -> int:
    """Bytes of one pass's output: count x pixels x 3 float32 samples + `per_pixel_bytes`
    of counters (shadow rays, ...) a pixel."""
    return int(count) * int(num_pixels) * 12 + int(num_pixels) * int(per_pixel_bytes)


def check_pass_fits(count: int, num_pixels: int, device, host_bytes: int | None = None,
                    per_pixel_bytes: int = 4) -> int:
    """Raise ManylightsError if a pass of `count` samples of `num_pixels` pixels cannot have
    its output buffer on the device (`device`: a pyopencl Device or Context; None skips
    that check) or its host copy in this machine's memory. Returns the bytes."""
    out = int(count) * int(num_pixels) * 12
    need = pass_bytes(count, num_pixels, per_pixel_bytes)
    per_sample = max(int(num_pixels) * 12, 1)
    limits = _device_limits(device)
    if limits is not None:
        total, single = limits
        if out > single or need > total:
            fit = max(1, min(single // per_sample, total // (2 * per_sample)))
            raise ManylightsError(
                f"a pass of {int(count)} spp over {int(num_pixels)} pixels needs a "
                f"{gib(out)} GiB output buffer; the device has {gib(total)} GiB (max single "
                f"allocation {gib(single)} GiB): give a smaller --pass-size (at most {fit})")
    host = host_memory_bytes() if host_bytes is None else host_bytes
    if host is not None and need > host:
        raise ManylightsError(
            f"a pass of {int(count)} spp over {int(num_pixels)} pixels needs {gib(need)} GiB "
            f"of host memory; this machine has {gib(host)} GiB: give a smaller --pass-size "
            f"(at most {max(1, host // (2 * per_sample))})")
    return need


def check_load_fits(need: int, path, what: str, line: int | None = None,
                    host_bytes: int | None = None) -> None:
    """Raise SceneError (located at `path`, `line`) if loading a mesh needs about `need`
    bytes, more than this machine has; `what` says where the number comes from."""
    host = host_memory_bytes() if host_bytes is None else host_bytes
    if host is not None and need > host:
        raise SceneError(f"{what}: loading it needs about {gib(need)} GiB of host memory; "
                         f"this machine has {gib(host)} GiB", os.fspath(path), line)


# pyopencl status codes that mean "out of memory" (cl.status_code names).
_OOM_CODES = ("MEM_OBJECT_ALLOCATION_FAILURE", "OUT_OF_RESOURCES", "OUT_OF_HOST_MEMORY")


def _is_device_oom(e: BaseException) -> bool:
    try:
        import pyopencl as cl
    except ImportError:
        return False
    if isinstance(e, cl.MemoryError):
        return True
    if not isinstance(e, cl.Error):
        return False
    codes = {getattr(cl.status_code, n) for n in _OOM_CODES if hasattr(cl.status_code, n)}
    try:
        code = e.code
    except Exception:   # an Error made from a plain message has no code
        code = None
    if code in codes:
        return True
    text = str(e)
    return any(n in text for n in _OOM_CODES)


@contextmanager
def device_memory_errors(what: str):
    """Turn pyopencl's out-of-memory errors raised inside into a one-line ManylightsError;
    every other exception passes through unchanged."""
    try:
        yield
    except Exception as e:
        if not _is_device_oom(e):
            raise
        detail = " ".join(str(e).split())[:120]
        raise ManylightsError(
            f"out of device memory while {what} ({detail or type(e).__name__}): try a smaller "
            f"film, fewer spp per pass (--pass-size), or a device with more memory") from None
