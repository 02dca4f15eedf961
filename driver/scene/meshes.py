"""Triangle meshes from Wavefront OBJ and Stanford PLY files, as (T, 3, 3) float64 arrays.

Only vertex positions and faces are read; normals, texture coordinates, materials and any
other property are skipped. Polygons are fan-triangulated, (v0, v[k], v[k+1]), as Mitsuba
does, and the winding of the file is kept. Malformed content raises SceneError located in
the mesh file; a file that cannot be read raises OSError, which the scene parser reports at
the line of the shape that names it. PLY headers and binary bodies are read by plyfile.
"""

from __future__ import annotations

import os

import numpy as np
import plyfile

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
#
# plyfile parses the header of every PLY variant and reads binary bodies: memory-mapped in one
# piece where every face is a triangle or every face a quad, row by row otherwise. ASCII bodies are read here: plyfile reads them one row at a time in Python, about
# ten times slower than one float64 parse of all the tokens (a 20 000-triangle heightfield:
# 1.7 s against 0.15 s).

_FACE_LISTS = ("vertex_indices", "vertex_index")
_MESH_ELEMENTS = ("vertex", "face")


def _ply_error(e: Exception, lines: dict, path: str) -> SceneError:
    """A plyfile error as a one-line SceneError, at the line of the element it names."""
    if isinstance(e, plyfile.PlyHeaderParseError):
        return SceneError(f"bad PLY header: {e.message}", path, e.line)
    if isinstance(e, plyfile.PlyElementParseError) and e.element is not None:
        where = f"element '{e.element.name}'" + (f" row {e.row}" if e.row is not None else "")
        return SceneError(f"PLY {where}: {e.message}", path, lines.get(e.element.name))
    return SceneError(f"bad PLY file: {' '.join(str(e).split())}", path)


def _ply_header(f, path: str):
    """(plyfile's PlyData of the header alone, {element name: its header line}); f is left
    at the start of the body."""
    # PlyData.read allocates each element's rows before reading them, so the counts must be
    # checked on the header alone: plyfile has no public call for that, hence its private
    # header parser (setup.cfg keeps plyfile below 2; the PLY tests cover it).
    try:
        header = plyfile.PlyData._parse_header(f)
    except plyfile.PlyParseError as e:
        raise _ply_error(e, {}, path) from None
    except UnicodeDecodeError:
        raise SceneError("not a PLY file, or a bad PLY header: bytes that are not ASCII before "
                         "its end_header line (of the first line's line ending)", path) from None
    except ValueError as e:   # (two elements or properties of one name)
        raise _ply_error(e, {}, path) from None
    end = f.tell()
    f.seek(0)
    text = f.read(end).decode("ascii").splitlines()
    lines = {}
    for lineno, line in enumerate(text, 1):
        w = line.split()
        if len(w) >= 2 and w[0] == "element":
            lines.setdefault(w[1], lineno)
    for el in header.elements:
        line = lines.get(el.name)
        if el.count < 0:
            raise SceneError(f"PLY element '{el.name}' has a negative count", path, line)
        for p in el.properties:
            if isinstance(p, plyfile.PlyListProperty) and np.dtype(p.len_dtype).kind == "f":
                raise SceneError("PLY list length must have an integer type", path, line)
    return header, lines


def _check_ply_counts(header, lines: dict, size: int, path: str):
    """Refuse a header whose vertex and face counts need more host memory than this
    machine has, before any of the body is read."""
    n_vert = sum(el.count for el in header.elements if el.name == "vertex")
    n_face = sum(el.count for el in header.elements if el.name == "face")
    need = size + PLY_BYTES_PER_VERTEX * n_vert + PLY_BYTES_PER_FACE * n_face
    if header.text:
        need += PLY_ASCII_BYTES_PER_VALUE * (3 * n_vert + 4 * n_face)
    el = max(header.elements, key=lambda e: e.count, default=None)
    check_load_fits(need, path, f"PLY header declares {n_vert} vertices and {n_face} faces",
                    lines.get(el.name) if el is not None else None)


def _binary_columns(f, header, lines: dict, path: str) -> dict:
    """{element name: {property: column}} of a binary body, a list property as an (N, k)
    array where its lists all have length k, else as a sequence of arrays."""
    face = next((el for el in header.elements if el.name == "face"), None)
    # Faces of one length (tried: triangles, then quads) can be memory-mapped; plyfile
    # checks every row's length against it and says so when one differs (or the body is
    # too short for that length). The last try reads row by row, faces of mixed lengths
    # (about 2.5 times slower than the reader this replaced) or the file's own error.
    tries = [{}]
    if face is not None:
        lists = [p.name for p in face.properties if isinstance(p, plyfile.PlyListProperty)]
        tries[:0] = [{"face": {name: k for name in lists}} for k in (3, 4)]
    for known in tries:
        f.seek(0)
        try:
            data = plyfile.PlyData.read(f, mmap="c", known_list_len=known)
        except plyfile.PlyElementParseError as e:
            if known and e.element is not None and e.element.name == "face":
                continue   # (a list of another length, or a body too short for this one)
            raise _ply_error(e, lines, path) from None
        except (plyfile.PlyParseError, ValueError, MemoryError) as e:
            raise _ply_error(e, lines, path) from None
        return {el.name: {p.name: el.data[p.name] for p in el.properties}
                for el in data.elements if el.name in _MESH_ELEMENTS}
    raise AssertionError("unreachable: the last try knows no list lengths")


def _list_length(x: float, name: str, path: str, line) -> int:
    """A list length read from an ascii body (parsed as float64)."""
    if not (x >= 0 and x % 1 == 0):
        raise SceneError(f"bad list length {x!r} in element '{name}'", path, line)
    return int(x)


def _ascii_element(values: np.ndarray, pos: int, el, path: str, line):
    """Read one element from an ascii body parsed into one float64 array of its tokens
    (exact for every PLY integer type): ({name: column}, position after it)."""
    def truncated():
        return SceneError(f"PLY body ends inside element '{el.name}'", path, line)

    props = [(p.name, isinstance(p, plyfile.PlyListProperty)) for p in el.properties]
    if el.count == 0 or not props:
        return {name: np.zeros((0, 0) if is_list else 0) for name, is_list in props}, pos
    # Fast path: if every list has the length it has in the first row, the rows have a
    # fixed layout and the element is one reshape. Checking every row's lengths against
    # the first row's proves the layout (row k starts where the layout says if rows
    # 0..k-1 had those lengths), so no other check is needed.
    lengths, q = [], pos
    for _, is_list in props:
        if q >= len(values):
            raise truncated()
        if is_list:
            n = _list_length(values[q], el.name, path, line)
            lengths.append(n)
            q += 1 + n
        else:
            q += 1
    stride = q - pos
    if pos + el.count * stride <= len(values):
        rows = values[pos:pos + el.count * stride].reshape(el.count, stride)
        offsets, li, col, ok = [], iter(lengths), 0, True
        for _, is_list in props:
            if is_list:
                n = next(li)
                ok = ok and bool((rows[:, col] == n).all())
                offsets.append((col + 1, n))
                col += 1 + n
            else:
                offsets.append((col, 1))
                col += 1
        if ok:
            cols = {name: rows[:, c] if not is_list else rows[:, c:c + n]
                    for (name, is_list), (c, n) in zip(props, offsets)}
            return cols, pos + el.count * stride

    # Rows of varying length: walk them one by one.
    cols = {name: [] for name, _ in props}
    q = pos
    for _ in range(el.count):
        for name, is_list in props:
            if q >= len(values):
                raise truncated()
            if not is_list:
                cols[name].append(values[q])
                q += 1
                continue
            n = _list_length(values[q], el.name, path, line)
            if q + 1 + n > len(values):
                raise truncated()
            cols[name].append(values[q + 1:q + 1 + n])
            q += 1 + n
    return {name: c if is_list else np.array(c) for (name, is_list), c in
            zip(props, cols.values())}, q


def _ascii_columns(f, header, lines: dict, path: str) -> dict:
    """{element name: {property: column}} of an ascii body, as _binary_columns gives them."""
    try:
        values = np.array(f.read().split(), dtype=np.float64)
    except ValueError:
        raise SceneError("non-numeric value in the PLY body", path) from None
    out, pos = {}, 0
    for el in header.elements:
        cols, pos = _ascii_element(values, pos, el, path, lines.get(el.name))
        out.setdefault(el.name, cols)
    return {name: cols for name, cols in out.items() if name in _MESH_ELEMENTS}


def _polygons(column) -> tuple[np.ndarray, np.ndarray]:
    """A list property's column as CSR: (length of each row's list, all items)."""
    if isinstance(column, np.ndarray) and column.dtype != object:
        return np.full(len(column), column.shape[1], np.int64), column.reshape(-1)
    counts = np.fromiter((len(r) for r in column), np.int64, len(column))
    return counts, np.concatenate(list(column)) if len(column) else np.zeros(0, np.int64)


def _mesh_properties(header, lines: dict, path: str) -> str | None:
    """Check that the header declares what a mesh needs; the name of the faces' index list
    (None where there is no face element)."""
    elements = {}
    for el in header.elements:
        elements.setdefault(el.name, el)
    if "vertex" not in elements:
        raise SceneError("PLY file has no 'vertex' element", path)
    kinds = {p.name: isinstance(p, plyfile.PlyListProperty)
             for p in elements["vertex"].properties}
    if any(kinds.get(k, True) for k in "xyz"):
        raise SceneError("PLY 'vertex' element needs scalar properties x, y and z",
                         path, lines.get("vertex"))
    if "face" not in elements:
        return None
    lists = [p.name for p in elements["face"].properties
             if isinstance(p, plyfile.PlyListProperty)]
    name = next((k for k in _FACE_LISTS if k in lists), None)
    if name is None:
        raise SceneError("PLY 'face' element needs a list property vertex_indices",
                         path, lines.get("face"))
    return name


def load_ply(path) -> np.ndarray:
    """The triangles of a PLY file (ascii, binary_little_endian or binary_big_endian):
    element `vertex` with x, y, z of any numeric type, element `face` with a list
    `vertex_indices` (or `vertex_index`) of integers. Other elements and properties are
    read past and ignored."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        # Read the header first: what it declares is checked before the body is read.
        header, lines = _ply_header(f, path)
        face_list = _mesh_properties(header, lines, path)
        _check_ply_counts(header, lines, os.fstat(f.fileno()).st_size, path)
        if header.text:
            cols_of = _ascii_columns(f, header, lines, path)
        else:
            cols_of = _binary_columns(f, header, lines, path)

    cols = cols_of["vertex"]
    # Float32 coordinates (most files) stay float32 until they are gathered into the
    # float64 triangles: no float64 copy of the vertices; any other type as float64.
    xyz = [cols[k] for k in "xyz"]
    dtype = np.float32 if all(np.asarray(c).dtype == np.float32 for c in xyz) else np.float64
    v = np.empty((len(xyz[0]), 3), dtype)
    for i, c in enumerate(xyz):
        v[:, i] = c
    if face_list is None:
        return np.zeros((0, 3, 3))
    line = lines.get("face")
    counts, flat = _polygons(cols_of["face"][face_list])
    if flat.dtype.kind == "f" and (flat % 1 != 0).any():
        raise SceneError("PLY face indices must be integers", path, line)
    if (counts < 3).any():
        raise SceneError(f"PLY face with {int(counts.min())} vertices (at least 3 needed)",
                         path, line)
    if ((flat < 0) | (flat >= len(v))).any():
        raise SceneError(f"PLY face refers to a vertex that does not exist "
                         f"({len(v)} vertices)", path, line)
    if len(counts) and (counts == 3).all():   # triangles already: the fan is the identity
        index = flat.reshape(-1, 3)
        if index.dtype.kind != "i":
            index = index.astype(np.int64)
    else:
        index = _fan(counts, flat.astype(np.int64))
    if v.dtype == np.float64:
        return v[index]
    # Widened block by block: no float32 copy of the whole mesh's triangles beside them.
    tris = np.empty((len(index), 3, 3))
    for a in range(0, len(index), 1 << 16):
        tris[a:a + (1 << 16)] = v[index[a:a + (1 << 16)]]
    return tris
