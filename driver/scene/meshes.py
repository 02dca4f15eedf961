"""Triangle meshes from Wavefront OBJ and Stanford PLY files, as (T, 3, 3) float64 arrays.

Only vertex positions and faces are read; normals, texture coordinates, materials and any
other property are skipped. Polygons are fan-triangulated, (v0, v[k], v[k+1]), as Mitsuba
does, and the winding of the file is kept. Malformed content raises SceneError located in
the mesh file; a file that cannot be read raises OSError, which the scene parser reports at
the line of the shape that names it.
"""

from __future__ import annotations

import os
import re
import struct

import numpy as np

from manylights.errors import SceneError
from manylights.renderer.memory import (OBJ_BYTES_PER_FILE_BYTE, PLY_ASCII_BYTES_PER_VALUE, PLY_BYTES_PER_FACE,
                     PLY_BYTES_PER_VERTEX, check_load_fits)


def _fan(counts: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons given as CSR (vertex count per polygon, concatenated
    vertex indices): (T, 3) indices, the triangles of each polygon consecutive."""
    counts = counts.astype(np.int64)   # a PLY's uchar counts would overflow their sums
    starts = np.cumsum(counts) - counts
    ntri = np.maximum(counts - 2, 0)
    first = np.repeat(starts, ntri)
    # k runs 1 .. count-2 within each polygon.
    k = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
    return np.stack([flat[first], flat[first + k], flat[first + k + 1]], axis=1)


# --------------------------------------------------------------------------------------- OBJ

def load_obj(path) -> np.ndarray:
    """The triangles of an OBJ file: `v x y z` and `f` lines (indices `i`, `i/t`, `i//n`,
    `i/t/n`, 1-based, negative ones relative to the vertices read so far)."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        # The file's size bounds what it can hold: refuse one too big to load here.
        size = os.fstat(f.fileno()).st_size
        check_load_fits(OBJ_BYTES_PER_FILE_BYTE * size, path,
                        f"OBJ file of {size} bytes")
        text = f.read().decode("utf-8", errors="replace")
    verts: list[tuple[float, float, float]] = []
    counts: list[int] = []
    flat: list[int] = []
    face_lines: list[int] = []
    for lineno, line in enumerate(text.split("\n"), 1):
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            if len(parts) < 4:
                raise SceneError("vertex needs x, y and z", path, lineno)
            try:
                verts.append((float(parts[1]), float(parts[2]), float(parts[3])))
            except ValueError:
                raise SceneError(f"bad vertex {line.strip()[:80]!r}", path, lineno) from None
        elif parts[0] == "f":
            if len(parts) < 4:
                raise SceneError("face needs at least 3 vertices", path, lineno)
            for tok in parts[1:]:
                try:
                    i = int(tok.split("/", 1)[0])
                except ValueError:
                    raise SceneError(f"bad face vertex {tok[:40]!r}", path, lineno) from None
                if i == 0:
                    raise SceneError("face vertex index 0 (OBJ indices start at 1)",
                                     path, lineno)
                # Relative indices resolve now; positive ones may point forward and are
                # checked once every vertex is known.
                flat.append(len(verts) + i if i < 0 else i - 1)
            counts.append(len(parts) - 1)
            face_lines.append(lineno)
    v = np.array(verts, dtype=np.float64).reshape(-1, 3)
    idx = np.array(flat, dtype=np.int64)
    c = np.array(counts, dtype=np.int64)
    bad = (idx < 0) | (idx >= len(v))
    if bad.any():
        face = int(np.searchsorted(np.cumsum(c), int(np.argmax(bad)), side="right"))
        raise SceneError(f"face refers to a vertex that does not exist ({len(v)} vertices)",
                         path, face_lines[face])
    return v[_fan(c, idx)]


# --------------------------------------------------------------------------------------- PLY

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
              "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
              "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_STRUCT_CODES = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I",
                 "f4": "f", "f8": "d"}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_END_HEADER = re.compile(rb"^end_header[ \t\r]*(?:\n|$)", re.MULTILINE)


class _Property:
    def __init__(self, name: str, item: str, count: str | None):
        self.name = name
        self.item = item     # numpy type code of the value (of each list item)
        self.count = count   # numpy type code of a list's length; None for a scalar


class _Element:
    def __init__(self, name: str, count: int, line: int):
        self.name = name
        self.count = count
        self.line = line
        self.props: list[_Property] = []


def _ply_header(data: bytes, path: str) -> tuple[str, list[_Element], int]:
    """(format, elements, offset of the body)."""
    end = _END_HEADER.search(data)
    if not data.startswith(b"ply") or end is None:
        raise SceneError("not a PLY file (no 'ply' ... 'end_header' header)", path)
    lines = data[:end.start()].decode("ascii", errors="replace").splitlines()
    if lines[0].strip() != "ply":
        raise SceneError("not a PLY file (first line is not 'ply')", path, 1)
    fmt = None
    elements: list[_Element] = []
    for lineno, line in enumerate(lines[1:], 2):
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format" and len(w) == 3 and w[1] in _PLY_FORMATS:
            fmt = w[1]
        elif w[0] == "element" and len(w) == 3 and w[2].isascii() and w[2].isdigit():
            elements.append(_Element(w[1], int(w[2]), lineno))
        elif w[0] == "property" and elements and len(w) == 3 and w[1] in _PLY_TYPES:
            elements[-1].props.append(_Property(w[2], _PLY_TYPES[w[1]], None))
        elif (w[0] == "property" and elements and len(w) == 5 and w[1] == "list"
              and w[2] in _PLY_TYPES and w[3] in _PLY_TYPES):
            if _PLY_TYPES[w[2]][0] == "f":
                raise SceneError("PLY list length must have an integer type", path, lineno)
            elements[-1].props.append(_Property(w[4], _PLY_TYPES[w[3]], _PLY_TYPES[w[2]]))
        else:
            raise SceneError(f"unsupported PLY header line {line.strip()[:80]!r}", path, lineno)
    if fmt is None:
        raise SceneError("PLY header has no (supported) format line", path)
    return fmt, elements, end.end()


# A list property is returned as CSR: (length of each row's list, all items concatenated);
# a scalar property as a (count,) array.

def _empty_columns(el: _Element) -> dict:
    """The columns of an element with no rows (or no properties, hence no bytes)."""
    return {p.name: np.zeros(0) if p.count is None else (np.zeros(0, np.int64), np.zeros(0))
            for p in el.props}


def _list_length(x: float, el: _Element, path: str) -> int:
    """A list length read from an ascii body (parsed as float64)."""
    if not (x >= 0 and x % 1 == 0):
        raise SceneError(f"bad list length {x!r} in element '{el.name}'", path, el.line)
    return int(x)


def _binary_element(buf: bytes, pos: int, el: _Element, endian: str, path: str):
    """Read one element from a binary body: ({name: column}, position after it)."""
    def truncated():
        return SceneError(f"PLY body ends inside element '{el.name}'", path, el.line)

    if el.count == 0 or not el.props:
        return _empty_columns(el), pos
    # Fast path: if every list has the length it has in the first row, the rows have a
    # fixed layout and the element is one np.frombuffer. Checking every row's lengths
    # against the first row's proves the layout (row k starts where the layout says if
    # rows 0..k-1 had those lengths), so no other check is needed.
    lengths, q = [], pos
    for p in el.props:
        if p.count is not None:
            size = np.dtype(p.count).itemsize
            if q + size > len(buf):
                raise truncated()
            n = int(np.frombuffer(buf, endian + p.count, 1, q)[0])
            lengths.append(n)
            q += size + max(n, 0) * np.dtype(p.item).itemsize
        else:
            q += np.dtype(p.item).itemsize
    if q > len(buf):
        raise truncated()   # (also keeps an absurd first length out of the dtype below)
    if all(n >= 0 for n in lengths):
        fields, li = [], iter(lengths)
        for j, p in enumerate(el.props):
            if p.count is None:
                fields.append((f"f{j}", endian + p.item))
            else:
                fields += [(f"c{j}", endian + p.count), (f"f{j}", endian + p.item, (next(li),))]
        dt = np.dtype(fields)
        if pos + el.count * dt.itemsize <= len(buf):
            rows = np.frombuffer(buf, dt, el.count, pos)
            li = iter(lengths)
            if all((rows[f"c{j}"] == next(li)).all() for j, p in enumerate(el.props)
                   if p.count is not None):
                cols = {}
                for j, p in enumerate(el.props):
                    f = rows[f"f{j}"]
                    cols[p.name] = f if p.count is None else (rows[f"c{j}"], f.reshape(-1))
                return cols, pos + el.count * dt.itemsize

    # Rows of varying length: walk them one by one.
    scalars = {p.name: [] for p in el.props if p.count is None}
    lists = {p.name: ([], []) for p in el.props if p.count is not None}
    q = pos

    def read(code: str, n: int = 1) -> tuple:
        nonlocal q
        fmt = f"{endian}{n}{_STRUCT_CODES[code]}"
        size = struct.calcsize(fmt)
        if q + size > len(buf):
            raise truncated()
        q += size
        return struct.unpack_from(fmt, buf, q - size)

    for _ in range(el.count):
        for p in el.props:
            if p.count is None:
                scalars[p.name].append(read(p.item)[0])
                continue
            n = read(p.count)[0]
            if n < 0:
                raise SceneError(f"negative list length in element '{el.name}'", path, el.line)
            lists[p.name][0].append(n)
            lists[p.name][1].extend(read(p.item, n))
    cols = {name: np.array(v) for name, v in scalars.items()}
    cols.update({name: (np.array(c, np.int64), np.array(v)) for name, (c, v) in lists.items()})
    return cols, q


def _ascii_element(values: np.ndarray, pos: int, el: _Element, path: str):
    """Read one element from an ascii body parsed into one float64 array of its tokens
    (exact for every PLY integer type): ({name: column}, position after it)."""
    def truncated():
        return SceneError(f"PLY body ends inside element '{el.name}'", path, el.line)

    if el.count == 0 or not el.props:
        return _empty_columns(el), pos
    # Same fixed-layout fast path as the binary reader, one token per value.
    lengths, q = [], pos
    for p in el.props:
        if q >= len(values):
            raise truncated()
        if p.count is None:
            q += 1
        else:
            n = _list_length(values[q], el, path)
            lengths.append(n)
            q += 1 + n
    stride = q - pos
    if pos + el.count * stride <= len(values):
        rows = values[pos:pos + el.count * stride].reshape(el.count, stride)
        offsets, li, col, ok = [], iter(lengths), 0, True
        for p in el.props:
            if p.count is None:
                offsets.append((col, 1))
                col += 1
            else:
                n = next(li)
                ok = ok and bool((rows[:, col] == n).all())
                offsets.append((col + 1, n))
                col += 1 + n
        if ok:
            cols = {}
            for p, (c, n) in zip(el.props, offsets):
                block = rows[:, c:c + n]
                cols[p.name] = (block[:, 0] if p.count is None else
                                (np.full(el.count, n, np.int64), block.reshape(-1)))
            return cols, pos + el.count * stride

    scalars = {p.name: [] for p in el.props if p.count is None}
    lists = {p.name: ([], []) for p in el.props if p.count is not None}
    q = pos
    for _ in range(el.count):
        for p in el.props:
            if q >= len(values):
                raise truncated()
            if p.count is None:
                scalars[p.name].append(values[q])
                q += 1
                continue
            n = _list_length(values[q], el, path)
            if q + 1 + n > len(values):
                raise truncated()
            lists[p.name][0].append(n)
            lists[p.name][1].append(values[q + 1:q + 1 + n])
            q += 1 + n
    cols = {name: np.array(v) for name, v in scalars.items()}
    cols.update({name: (np.array(c, np.int64), np.concatenate(v) if v else np.zeros(0))
                 for name, (c, v) in lists.items()})
    return cols, q


_PLY_HEADER_CHUNK = 1 << 16


def _check_ply_counts(elements: list[_Element], ascii_body: bool, size: int, path: str):
    """Refuse a header whose vertex and face counts need more host memory than this
    machine has, before any of the body is read."""
    n_vert = sum(el.count for el in elements if el.name == "vertex")
    n_face = sum(el.count for el in elements if el.name == "face")
    need = size + PLY_BYTES_PER_VERTEX * n_vert + PLY_BYTES_PER_FACE * n_face
    if ascii_body:
        need += PLY_ASCII_BYTES_PER_VALUE * (3 * n_vert + 4 * n_face)
    el = max(elements, key=lambda e: e.count, default=None)
    check_load_fits(need, path, f"PLY header declares {n_vert} vertices and {n_face} faces",
                    el.line if el is not None else None)


def load_ply(path) -> np.ndarray:
    """The triangles of a PLY file (ascii, binary_little_endian or binary_big_endian):
    element `vertex` with x, y, z of any numeric type, element `face` with a list
    `vertex_indices` (or `vertex_index`) of integers. Other elements and properties are
    read past and ignored."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        # Read the header first and check the counts it declares before the body.
        data = f.read(_PLY_HEADER_CHUNK)
        end = _END_HEADER.search(data)
        if end is None or end.end() >= len(data):   # (the chunk may cut 'end_header\r\n')
            data += f.read()
        fmt, elements, pos = _ply_header(data, path)
        endian = _PLY_FORMATS[fmt]
        _check_ply_counts(elements, endian is None, os.fstat(f.fileno()).st_size, path)
        data += f.read()
    if endian is None:
        try:
            body = np.array(data[pos:].split(), dtype=np.float64)
        except ValueError:
            raise SceneError("non-numeric value in the PLY body", path) from None
        pos = 0
    cols_of = {}
    for el in elements:
        if endian is None:
            cols, pos = _ascii_element(body, pos, el, path)
        else:
            cols, pos = _binary_element(data, pos, el, endian, path)
        cols_of.setdefault(el.name, (el, cols))

    if "vertex" not in cols_of:
        raise SceneError("PLY file has no 'vertex' element", path)
    el, cols = cols_of["vertex"]
    if any(not isinstance(cols.get(k), np.ndarray) for k in "xyz"):
        raise SceneError("PLY 'vertex' element needs scalar properties x, y and z",
                         path, el.line)
    v = np.stack([cols[k] for k in "xyz"], axis=1).astype(np.float64)
    if "face" not in cols_of:
        return np.zeros((0, 3, 3))
    el, cols = cols_of["face"]
    faces = cols.get("vertex_indices", cols.get("vertex_index"))
    if not isinstance(faces, tuple):
        raise SceneError("PLY 'face' element needs a list property vertex_indices",
                         path, el.line)
    counts, flat = faces
    if flat.dtype.kind == "f" and (flat % 1 != 0).any():
        raise SceneError("PLY face indices must be integers", path, el.line)
    if (counts < 3).any():
        raise SceneError(f"PLY face with {int(counts.min())} vertices (at least 3 needed)",
                         path, el.line)
    if ((flat < 0) | (flat >= len(v))).any():
        raise SceneError(f"PLY face refers to a vertex that does not exist "
                         f"({len(v)} vertices)", path, el.line)
    return v[_fan(counts, flat.astype(np.int64))]
