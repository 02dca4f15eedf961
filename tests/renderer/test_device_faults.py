"""Device faults are one clear message: a kernel that does not compile names the cl/ file and
line of the error; no OpenCL platform says what to install."""

from pathlib import Path

import pyopencl as cl
import pytest

from manylights.renderer import device

from manylights.renderer import program as kernels
from manylights.errors import ManylightsError
from manylights.scene.mitsuba_xml import load_scene

CORNELL = Path(__file__).resolve().parents[2] / "scenes" / "cornell-36.xml"


def test_build_failure_names_the_cl_file_and_line(monkeypatch):
    real = kernels.cl_source

    def broken(name):
        text = real(name)
        if name == "lights/uniform.cl":
            lines = text.splitlines()
            lines.insert(4, "this is not OpenCL C;")  # becomes line 5 of the file
            text = "\n".join(lines)
        return text

    monkeypatch.setattr(kernels, "cl_source", broken)
    ctx, _, _ = device.get_context()
    spec = kernels.render_program_spec(load_scene(CORNELL), "uniform")
    with pytest.raises(ManylightsError) as e:
        kernels.build(ctx, spec)
    msg = str(e.value)
    assert "OpenCL build failed" in msg and "lights/uniform.cl:5:" in msg, msg
    assert "\n" not in msg


def test_no_opencl_platform_is_a_clear_error(monkeypatch):
    def none():
        raise cl.LogicError("clGetPlatformIDs failed: PLATFORM_NOT_FOUND_KHR")

    monkeypatch.setattr(cl, "get_platforms", none)
    with pytest.raises(ManylightsError, match="no OpenCL platform found"):
        device.select_device(None)
