"""Every stored struct of the generated header has its numpy dtype's layout on the device
(sizeof and every field's offset), and its C text is made from that dtype's fields."""

import re

import numpy as np
import pyopencl as cl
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
