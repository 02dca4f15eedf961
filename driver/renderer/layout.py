"""Declaring once what the host and the device share, and writing the C text from it.

- `Constant`: a name, a value and a comment; manylights.constants is the one table of them,
  emitted as #defines.
- `Struct`: a stored struct as its fields (name, numpy base type, shape, comment). The numpy
  dtype is made from the fields and the C typedef is written from the same fields, so the
  two cannot differ; tests/renderer/test_layouts.py checks the device's sizeof and offsetof.
- `Param`: one kernel parameter (a buffer of some element type, or a scalar), with its
  comment and, for buffers of the scene, how many elements a scene of T triangles and N
  lights needs (the memory estimate).
- `Signature`: an ordered parameter list, written as a C macro for the kernel's parameter
  list and turned into the host's argument tuple *by name*, so that the order cannot drift.
- `scene_typedef`, `scene_fill`: the device `Scene` (a struct of pointers into the buffers)
  and its initialiser from same-named parameters; the fields a view does not set are zero
  (NULL pointers, zero counts).
- `Counter`: a per-work-item count the render kernels write (struct Counters).
- `LightStructure`: a light structure built on the host (its buffers, builder and memory).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping

import numpy as np

# numpy base types of stored fields and their C names.
C_NAMES = {"<f4": "float", "<i4": "int", "<u4": "uint", "<i8": "long", "<u8": "ulong",
           "<f8": "double", "|u1": "uchar", "|i1": "char", "<u2": "ushort", "<i2": "short"}
# C scalar and element types the parameters use: size in bytes, numpy type of a scalar.
C_SCALARS = {"float": (4, np.float32), "int": (4, np.int32), "uint": (4, np.uint32),
             "long": (8, np.int64), "ulong": (8, np.uint64), "double": (8, np.float64),
             "uchar": (1, np.uint8), "char": (1, np.int8), "uint2": (8, None),
             "float4": (16, None)}


def _comment(text: str, indent: str = "") -> str:
    """`text` as a C block comment, wrapped at 96 columns."""
    words = text.split()
    lines, line = [], ""
    width = 96 - len(indent) - 3
    for w in words:
        if line and len(line) + 1 + len(w) > width:
            lines.append(line)
            line = w
        else:
            line = f"{line} {w}" if line else w
    lines.append(line)
    if len(lines) == 1:
        return f"{indent}/* {lines[0]} */"
    body = "\n".join(f"{indent} * {ln}" for ln in lines[1:])
    return f"{indent}/* {lines[0]}\n{body} */"


# ---------------------------------------------------------------------------------------------
# Constants

@dataclass(frozen=True)
class Constant:
    name: str
    value: int | float
    comment: str
    ctype: str = "int"    # "int", "uint" or "float": how the #define is written

    def c_value(self) -> str:
        v = self.value
        if self.ctype == "float":
            v = float(v)
            m, e = math.frexp(v)
            if v != 0 and m == 0.5:          # a power of two: exact in hex
                return f"0x1.0p{e - 1}f"
            return f"{v!r}f"
        v = int(v)
        if self.ctype == "uint":
            return f"{v}u"
        if v == -2**31:                      # -2147483648 would be a long negated
            return "(-2147483647 - 1)"
        return f"({v})" if v < 0 else str(v)

    def c_define(self) -> str:
        return f"{_comment(self.comment)}\n#define {self.name} {self.c_value()}"


class ConstantTable:
    """Constants in declaration order; `add` returns the value, for the Python name."""

    def __init__(self):
        self.constants: dict[str, Constant] = {}

    def add(self, name: str, value, comment: str, ctype: str | None = None):
        if name in self.constants:
            raise ValueError(f"constant {name} declared twice")
        if ctype is None:
            ctype = "float" if isinstance(value, float) else "int"
        self.constants[name] = Constant(name, value, comment, ctype)
        return value

    def c_text(self) -> str:
        return "\n".join(c.c_define() for c in self.constants.values())


# ---------------------------------------------------------------------------------------------
# Stored structs

@dataclass(frozen=True)
class Field:
    name: str
    base: str                    # numpy base type: "<f4", "<i4", ...
    shape: tuple[int, ...] = ()
    comment: str = ""


class Struct:
    """A struct stored in a device buffer: `fields` are (name, numpy base type[, shape[,
    comment]]) tuples. Stored vectors are float[3], never float3 (16 bytes on the device)."""

    def __init__(self, name: str, doc: str, fields: Iterable[tuple]):
        self.name = name
        self.doc = doc
        self.fields = tuple(Field(f[0], f[1], tuple(f[2]) if len(f) > 2 else (),
                                  f[3] if len(f) > 3 else "") for f in fields)
        for f in self.fields:
            if np.dtype(f.base).str not in C_NAMES:
                raise ValueError(f"{name}.{f.name}: no C type for numpy {f.base}")
        self.dtype = np.dtype([(f.name, f.base, f.shape) for f in self.fields])

    @property
    def itemsize(self) -> int:
        return self.dtype.itemsize

    def c_typedef(self) -> str:
        decls = []
        for f in self.fields:
            dims = "".join(f"[{n}]" for n in f.shape)
            decls.append((f"    {C_NAMES[np.dtype(f.base).str]} {f.name}{dims};", f.comment))
        width = max(len(d) for d, _ in decls) + 1
        body = "\n".join(f"{d:<{width}} /* {c} */" if c else d for d, c in decls)
        doc = _comment(self.doc) + "\n" if self.doc else ""
        return f"{doc}typedef struct {{\n{body}\n}} {self.name};"

    def __repr__(self):
        return f"Struct({self.name})"


# ---------------------------------------------------------------------------------------------
# Kernel parameters

@dataclass(frozen=True)
class Param:
    name: str
    element: Struct | str          # a buffer's element type, or a scalar's C type
    comment: str = ""
    buffer: bool = True
    writable: bool = False
    # C expression: elements of the buffer each work-item owns (the Scene's pointer is
    # advanced by item * per_item), or None: the buffer is shared.
    per_item: str | None = None
    # Elements a scene of (triangles, lights) needs, for the memory estimate; None: not
    # counted (sized per pass, or negligible).
    count: Callable[[int, int], int] | None = field(default=None, compare=False)

    @property
    def c_type(self) -> str:
        return self.element.name if isinstance(self.element, Struct) else self.element

    @property
    def itemsize(self) -> int:
        if isinstance(self.element, Struct):
            return self.element.itemsize
        return C_SCALARS[self.element][0]

    def c_decl(self) -> str:
        if not self.buffer:
            return f"{self.c_type} {self.name}"
        return f"global {'' if self.writable else 'const '}{self.c_type} *{self.name}"

    def host_value(self, value):
        """What the host passes for this parameter: a buffer (None for NULL) as it is, a
        scalar as its numpy type (checked to fit)."""
        if self.buffer:
            return value
        t = C_SCALARS[self.element][1]
        try:
            v = t(value)
        except OverflowError:
            v = None
        if v is None or v != value:
            raise ValueError(f"kernel parameter {self.name}={value!r} does not fit {self.c_type}")
        return v

    def estimate_bytes(self, num_triangles: int, num_lights: int) -> int:
        if self.count is None:
            return 0
        return int(self.count(int(num_triangles), int(num_lights))) * self.itemsize


def buffer(name: str, element: Struct | str, comment: str = "", *, writable: bool = False,
           per_item: str | None = None, count=None) -> Param:
    return Param(name, element, comment, True, writable, per_item, count)


def scalar(name: str, ctype: str, comment: str = "") -> Param:
    if C_SCALARS.get(ctype, (0, None))[1] is None:
        raise ValueError(f"{name}: no scalar C type {ctype}")
    return Param(name, ctype, comment, buffer=False)


class Signature:
    """An ordered list of kernel parameters: the C parameter list as macro `macro`, and the
    host's arguments taken by name."""

    def __init__(self, macro: str, params: Iterable[Param]):
        self.macro = macro
        self.params = tuple(params)
        names = [p.name for p in self.params]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"{macro}: parameters declared twice: {sorted(dup)}")
        self.names = tuple(names)

    def c_params(self, indent: str = "    ") -> str:
        """The parameter list as text, one a line (no macro)."""
        return (",\n" + indent).join(p.c_decl() for p in self.params)

    def c_macro(self) -> str:
        width = max(len(p.c_decl()) for p in self.params) + 1
        lines = []
        for i, p in enumerate(self.params):
            decl = p.c_decl() + ("," if i + 1 < len(self.params) else "")
            text = f"    {decl:<{width}} /* {p.comment} */" if p.comment else f"    {decl}"
            lines.append(text)
        return f"#define {self.macro} \\\n" + " \\\n".join(lines)

    def args(self, values: Mapping) -> tuple:
        """The host's arguments in this signature's order, from `values` by name."""
        missing = [n for n in self.names if n not in values]
        if missing:
            raise KeyError(f"{self.macro}: no value for {', '.join(missing)}")
        return tuple(p.host_value(values[p.name]) for p in self.params)


# ---------------------------------------------------------------------------------------------
# The device Scene

def scene_typedef(params: Iterable[Param], doc: str) -> str:
    """`typedef struct {...} Scene;` with one field per parameter, named alike."""
    decls = [(f"    {p.c_decl()};", p.comment) for p in params]
    width = max(len(d) for d, _ in decls) + 1
    body = "\n".join(f"{d:<{width}} /* {c} */" if c else d for d, c in decls)
    return f"{_comment(doc)}\ntypedef struct {{\n{body}\n}} Scene;"


def scene_initialiser(params: Iterable[Param], item: str = "item", indent: str = "    ") -> str:
    """`{ .name = name, ... }`: the Scene of the same-named parameters in scope, a per-item
    buffer advanced to work-item `item`'s share; fields not listed are zero."""
    parts = []
    for p in params:
        value = p.name
        if p.per_item is not None:
            value = f"{p.name} + (size_t)({item}) * (size_t)({p.per_item})"
        parts.append(f"{indent}    .{p.name} = {value}")
    return "{\n" + ",\n".join(parts) + f"\n{indent}}}"


def scene_fill_macro(macro: str, params: Iterable[Param], doc: str) -> str:
    """`#define MACRO(s, item) Scene s = {...}` (scene_initialiser) as one macro."""
    init = scene_initialiser(params, "(item)").replace("\n", " \\\n")
    return f"{_comment(doc)}\n#define {macro}(s, item) Scene s = {init}"


# ---------------------------------------------------------------------------------------------
# Counters

@dataclass(frozen=True)
class Counter:
    name: str
    comment: str


def counters_c(counters: Iterable[Counter], doc: str) -> str:
    """struct Counters (one uint each), COUNTERS_PER_ITEM, and store_counters, which writes a
    work-item's counters to its COUNTERS_PER_ITEM slots of a buffer, in declaration order."""
    counters = tuple(counters)
    decls = [(f"    uint {c.name};", c.comment) for c in counters]
    width = max(len(d) for d, _ in decls) + 1
    body = "\n".join(f"{d:<{width}} /* {c} */" for d, c in decls)
    stores = "\n".join(
        f"    out[COUNTERS_PER_ITEM * i{f' + {k}' if k else ''}] = c.{c.name};"
        for k, c in enumerate(counters))
    return (f"{_comment(doc)}\ntypedef struct {{\n{body}\n}} Counters;\n\n"
            f"#define COUNTERS_PER_ITEM {len(counters)}\n\n"
            f"ALWAYS_INLINE void store_counters(global uint *out, uint i, Counters c)\n"
            f"{{\n{stores}\n}}")


# ---------------------------------------------------------------------------------------------
# Light structures

@dataclass(frozen=True)
class LightStructure:
    """A structure built on the host for some estimators (registry rows name it), only when
    one of them is used: its kernel buffers, its builder (scene, the scene's binary BVH or
    None) -> {buffer name: array}, and the host memory its build peaks at, as a function of
    (triangles, lights). Its device memory is its buffers' (Param.count)."""
    name: str
    doc: str
    buffers: tuple[Param, ...]
    build: Callable = field(compare=False)
    host_peak_bytes: Callable[[int, int], int] = field(default=lambda t, n: 0, compare=False)

    def device_bytes(self, num_triangles: int, num_lights: int) -> dict[str, int]:
        return {p.name: p.estimate_bytes(num_triangles, num_lights) for p in self.buffers}
