"""Tiny test kernels around the device functions of cl/, built from the same sources."""

import pyopencl as cl

from manylights.renderer.program import COMMON_HEAD, assemble, device_options


def build_test_program(ctx, kernel_source: str, defines=(), files=COMMON_HEAD):
    src = assemble(list(files)) + '\n#line 1 "test-kernel"\n' + kernel_source
    return cl.Program(ctx, src).build(options=["-D" + d for d in defines] + device_options(ctx))
