"""How much memory a scene and a pass need, checked against the host and the device before
allocating, and the device's out-of-memory errors turned into one-line ManylightsErrors.

Byte counts per triangle and per light (measured with tracemalloc on 10^4 .. 10^5 random
triangles / lights, numpy 2, rounded up):

- device: triangles in packets of four (manylights.accel.wide_bvh), about 1.33 slots a triangle
  (leaves of up to four triangles are padded to whole packets), a slot 36 B of float32
  vertices + 4 B material + 4 B light; wide BVH nodes 128 B, about 0.175 per triangle; the
  direct integrator's emitter BVH, the same again for the (at most two) triangles of each
  area light; lights 80 B (LIGHT_DTYPE); alias table 16 B a light;
  light tree 48 B x (2N - 1) nodes + 8 B trail a light.
- host: the scene's float64 triangles (72 B) + material and light indices (8 B); the BVH
  build peaks at about 1000 B a triangle (its level-by-level arrays), the upload makes a
  float64 and a float32 reordered copy (108 B); the lights are 100 B each on the host, the
  light tree build peaks at about 780 B a light, the alias build at about 120 B.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

from manylights.errors import ManylightsError, SceneError

GiB = float(1 << 30)

# Device bytes.
SLOTS_PER_TRIANGLE = 1.34
DEVICE_SLOT_BYTES = 36 + 4 + 4
DEVICE_TRIANGLE_BYTES = SLOTS_PER_TRIANGLE * DEVICE_SLOT_BYTES
BVH_NODES_PER_TRIANGLE = 0.18
BVH_NODE_BYTES = 128
EMITTER_TRIANGLES_PER_LIGHT = 2
LIGHT_BYTES = 80
ALIAS_BYTES_PER_LIGHT = 16
TREE_NODE_BYTES = 48
TREE_TRAIL_BYTES = 8
# Host bytes.
HOST_TRIANGLE_BYTES = 72 + 8           # scene.triangles float64 + tri_material + tri_light
HOST_BVH_BUILD_PEAK_PER_TRIANGLE = 1000
HOST_UPLOAD_COPY_PER_TRIANGLE = 72 + 36
HOST_LIGHT_BYTES = 4 + 4 * 24          # type + p, e1, e2, emission (float64)
HOST_TREE_BUILD_PEAK_PER_LIGHT = 300   # benchmarks/light_memory.py: 261 B at 10^6
HOST_ALIAS_BUILD_PEAK_PER_LIGHT = 120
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
    single buffer, 'host': peak on the host while building and uploading, and the parts}."""
    t, n = int(num_triangles), int(num_lights)
    structures = set(structures or ())
    dev = {
        "triangles": int(DEVICE_TRIANGLE_BYTES * t),
        "bvh": int(BVH_NODES_PER_TRIANGLE * max(t, 1) + 1) * BVH_NODE_BYTES,
        "lights": LIGHT_BYTES * max(n, 1),
    }
    if "emitters" in structures:
        e = EMITTER_TRIANGLES_PER_LIGHT * n
        dev["emitters"] = (int(DEVICE_TRIANGLE_BYTES * e)
                           + int(BVH_NODES_PER_TRIANGLE * max(e, 1) + 1) * BVH_NODE_BYTES)
    host_build = HOST_BVH_BUILD_PEAK_PER_TRIANGLE * t + HOST_UPLOAD_COPY_PER_TRIANGLE * t
    if "alias" in structures:
        dev["alias"] = ALIAS_BYTES_PER_LIGHT * max(n, 1)
        host_build = max(host_build, HOST_ALIAS_BUILD_PEAK_PER_LIGHT * n)
    if "tree" in structures:
        dev["tree"] = TREE_NODE_BYTES * max(2 * n - 1, 1) + TREE_TRAIL_BYTES * max(n, 1)
        host_build = max(host_build, HOST_TREE_BUILD_PEAK_PER_LIGHT * n)
    largest = max(int(36 * SLOTS_PER_TRIANGLE * t), dev["bvh"], dev["lights"], dev.get("alias", 0),
                  TREE_NODE_BYTES * max(2 * n - 1, 1) if "tree" in structures else 0)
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
