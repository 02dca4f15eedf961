"""Binary PLY meshes written from arrays: what a generated scene holds when it has too many
lights to write each as an XML element.

One vertex element (x, y, z as float32) and one face element (a `uchar int` index list of
three): triangles only, as Mitsuba 3's PLY reader takes no other face ("is this a triangle
mesh?!"). Little-endian, each element written with one `tobytes`, no loop over the faces.
"""

from __future__ import annotations

import numpy as np


def ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """A binary little-endian PLY of vertices (V, 3) and triangles faces (F, 3) (indices)."""
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got {faces.shape}")
    if faces.size and not (0 <= faces.min() and faces.max() < len(vertices) < 2 ** 31):
        raise ValueError("face indices must refer to the vertices (int32)")
    rec = np.empty(len(faces), [("n", "u1"), ("v", "<i4", (3,))])
    rec["n"] = 3
    rec["v"] = faces
    header = ["ply", "format binary_little_endian 1.0", "comment manylights generate",
              f"element vertex {len(vertices)}", "property float x", "property float y",
              "property float z", f"element face {len(faces)}",
              "property list uchar int vertex_indices", "end_header\n"]
    return ("\n".join(header).encode("ascii") + vertices.astype("<f4").tobytes()
            + rec.tobytes())


def triangles_ply(triangles: np.ndarray) -> bytes:
    """Separate triangles (T, 3, 3), three vertices each (none shared), as PLY."""
    t = np.asarray(triangles).reshape(-1, 3, 3)
    return ply_bytes(t.reshape(-1, 3), np.arange(3 * len(t), dtype=np.int32).reshape(-1, 3))


# An axis-aligned box's corners (index bits: x, y, z at their high side) and its six faces as
# quads (v0, v1, v2, v3), each wound so that cross(v1 - v0, v2 - v0) points out of the box,
# and written as the triangles (v0, v1, v2), (v0, v2, v3).
_BOX_CORNERS = np.array([[(i & 1), (i >> 1 & 1), (i >> 2 & 1)] for i in range(8)], np.float64)
_BOX_QUADS = np.array([[1, 3, 7, 5], [0, 4, 6, 2],    # +x, -x
                       [2, 6, 7, 3], [0, 1, 5, 4],    # +y, -y
                       [4, 5, 7, 6], [0, 2, 3, 1]])   # +z, -z


def boxes_ply(lo: np.ndarray, hi: np.ndarray) -> bytes:
    """Axis-aligned boxes from corners lo (B, 3) to hi (B, 3) as one PLY, 12 triangles a box."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = lo[:, None, :] + _BOX_CORNERS[None] * (hi - lo)[:, None, :]
    tris = _BOX_QUADS[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3)
    faces = (tris[None] + 8 * np.arange(len(lo))[:, None, None]).reshape(-1, 3)
    return ply_bytes(corners.reshape(-1, 3), faces.astype(np.int32))
