"""Choosing an OpenCL device: by name substring, else PoCL if present, else the first."""

from __future__ import annotations

from dataclasses import dataclass

from manylights.errors import ManylightsError


@dataclass
class DeviceInfo:
    platform: str
    name: str
    version: str

    def __str__(self) -> str:
        return f"{self.platform}: {self.name}"


def _platforms():
    import pyopencl as cl
    try:
        return cl.get_platforms()
    except cl.Error as e:  # e.g. PLATFORM_NOT_FOUND_KHR when no ICD is installed
        raise ManylightsError(f"no OpenCL platform found ({e}); install pyopencl[pocl]") from None


def list_devices():
    out = []
    for p in _platforms():
        for d in p.get_devices():
            out.append((p, d))
    return out


def describe(p, d) -> DeviceInfo:
    return DeviceInfo(p.name.strip(), d.name.strip(), d.version.strip())


def select_device(substring: str | None = None):
    """Return (platform, device). `substring` matches, case-insensitively, 'platform: device'."""
    devices = list_devices()
    if not devices:
        raise ManylightsError("no OpenCL device found; install pyopencl[pocl]")
    if substring:
        s = substring.lower()
        hits = [(p, d) for p, d in devices if s in str(describe(p, d)).lower()]
        if not hits:
            names = "; ".join(str(describe(p, d)) for p, d in devices)
            raise ManylightsError(f"no OpenCL device matches '{substring}' (have: {names})")
        return hits[0]
    for p, d in devices:
        if "portable computing language" in p.name.lower() or "pocl" in p.name.lower():
            return p, d
    return devices[0]


_CONTEXTS = {}


def get_context(substring: str | None = None):
    """A context and queue for the chosen device, made once per process."""
    import pyopencl as cl
    p, d = select_device(substring)
    key = (p.int_ptr, d.int_ptr)
    if key not in _CONTEXTS:
        ctx = cl.Context([d])
        queue = cl.CommandQueue(ctx, properties=cl.command_queue_properties.PROFILING_ENABLE)
        _CONTEXTS[key] = (ctx, queue, describe(p, d))
    return _CONTEXTS[key]
