"""Every struct's numpy dtype matches the device's sizeof and field offsets."""

import numpy as np
import pyopencl as cl

from manylights.renderer.records import STRUCTS

from clprograms import build_test_program


def _layout_kernel():
    lines = []
    for name, dt in STRUCTS.items():
        lines.append(f"    {{ {name} x; out[k++] = (int)sizeof({name});")
        for field in dt.names:
            lines.append(f"      out[k++] = (int)((private char *)&x.{field} - (private char *)&x);")
        lines.append("    }")
    body = "\n".join(lines)
    return f"kernel void layout(global int *out) {{\n    int k = 0;\n{body}\n}}\n"


def test_struct_layouts_match_device(ctx_factory):
    ctx = ctx_factory()
    queue = cl.CommandQueue(ctx)
    prg = build_test_program(ctx, _layout_kernel(), files=["types.cl"])
    n = sum(1 + len(dt.names) for dt in STRUCTS.values())
    out = np.zeros(n, np.int32)
    buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
    prg.layout(queue, (1,), None, buf)
    cl.enqueue_copy(queue, out, buf)
    k = 0
    for name, dt in STRUCTS.items():
        assert out[k] == dt.itemsize, f"sizeof({name})"
        k += 1
        for field in dt.names:
            assert out[k] == dt.fields[field][1], f"offsetof({name}, {field})"
            k += 1
