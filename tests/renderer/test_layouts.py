"""Every stored struct of the generated header has its numpy dtype's layout on the device
(sizeof and every field's offset), and its C text is made from that dtype's fields; the render
kernels' parameters are those the host's arguments are made from, taken by name."""

import re
from pathlib import Path

import numpy as np
import pyopencl as cl
import pytest
from pyopencl.tools import match_dtype_to_c_struct

from manylights.renderer.header import STORED_STRUCTS, header_text
from manylights.renderer.layout import C_NAMES

from clprograms import build_test_program


def _layout_kernel():
    lines = []
    for st in STORED_STRUCTS:
        lines.append(f"    {{ {st.name} x; out[k++] = (int)sizeof({st.name});")
        for field in st.dtype.names:
            lines.append(f"      out[k++] = (int)((private char *)&x.{field} - (private char *)&x);")
        lines.append("    }")
    body = "\n".join(lines)
    return f"kernel void layout(global int *out) {{\n    int k = 0;\n{body}\n}}\n"


def test_struct_layouts_match_device(ctx_factory):
    ctx = ctx_factory()
    queue = cl.CommandQueue(ctx)
    prg = build_test_program(ctx, _layout_kernel(), files=["types.cl"])
    n = sum(1 + len(st.dtype.names) for st in STORED_STRUCTS)
    out = np.zeros(n, np.int32)
    buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
    prg.layout(queue, (1,), None, buf)
    cl.enqueue_copy(queue, out, buf)
    k = 0
    for st in STORED_STRUCTS:
        dt = st.dtype
        assert out[k] == dt.itemsize, f"sizeof({st.name})"
        k += 1
        for field in dt.names:
            assert out[k] == dt.fields[field][1], f"offsetof({st.name}, {field})"
            k += 1


def test_pyopencl_finds_the_same_layout(ctx_factory):
    """pyopencl's own check of a dtype against the device's struct of the same fields: the
    padding a C compiler would add is the padding the dtype has (none unexpected)."""
    dev = ctx_factory().devices[0]
    for st in STORED_STRUCTS:
        dt, _ = match_dtype_to_c_struct(dev, st.name, st.dtype)
        assert dt == st.dtype, st.name


def test_typedefs_are_written_from_the_fields():
    text = re.sub(r"/\*.*?\*/", "", header_text(), flags=re.S)
    for st in STORED_STRUCTS:
        body = re.search(r"typedef struct \{([^}]*)\} " + st.name + ";", text).group(1)
        for f in st.fields:
            dims = "".join(f"[{d}]" for d in f.shape)
            assert f"    {C_NAMES[np.dtype(f.base).str]} {f.name}{dims};" in body, (st.name, f)
        # One declaration a field, nothing else.
        assert body.count(";") == len(st.fields), st.name


def test_render_kernels_take_the_declared_parameters(ctx_factory):
    """The compiled render kernels' arguments are, in order, by name and by type, the
    declared signatures that the host's arguments are made from (Signature.args)."""
    from manylights.renderer.program import device_options, render_program_spec
    from manylights.renderer.scene_params import RENDER_PASS, RENDER_PASS_SUMS
    from manylights.scene.mitsuba_xml import load_scene
    ctx = ctx_factory()
    scene = load_scene(Path(__file__).resolve().parents[2] / "scenes" / "cornell-1.xml")
    spec = render_program_spec(scene, "uniform")
    prg = cl.Program(ctx, spec.source()).build(
        options=spec.options + device_options(ctx) + ["-cl-kernel-arg-info"])
    kernels = {k.function_name for k in prg.all_kernels()}
    for name, sig in (("render_pass", RENDER_PASS), ("render_pass_sums", RENDER_PASS_SUMS)):
        if name not in kernels:         # render_pass_sums needs doubles
            continue
        k = cl.Kernel(prg, name)
        n = k.get_info(cl.kernel_info.NUM_ARGS)
        got = [(k.get_arg_info(i, cl.kernel_arg_info.NAME),
                k.get_arg_info(i, cl.kernel_arg_info.TYPE_NAME)) for i in range(n)]
        want = [(p.name, p.c_type + ("*" if p.buffer else "")) for p in sig.params]
        assert got == want, name


def test_arguments_are_taken_by_name():
    from manylights.renderer.layout import Signature, buffer, scalar
    sig = Signature("P", [buffer("a", "float"), buffer("b", "float"), scalar("n", "uint")])
    args = sig.args({"n": 3, "b": "B", "a": "A"})
    assert args[:2] == ("A", "B") and args[2] == 3 and isinstance(args[2], np.uint32)
    with pytest.raises(KeyError, match="no value for b"):
        sig.args({"a": "A", "n": 1})
    with pytest.raises(ValueError, match="does not fit uint"):
        sig.args({"a": "A", "b": "B", "n": -1})
    with pytest.raises(ValueError, match="declared twice"):
        Signature("Q", [scalar("n", "int"), scalar("n", "int")])
