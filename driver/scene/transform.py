"""4x4 float64 affine transforms, built as Mitsuba 3 builds them.

A transform maps local (object) coordinates to world coordinates and acts on column
vectors, so `b @ a` applies `a` first, then `b` (the order of a Mitsuba `<transform>`, whose
later children are applied after the earlier ones). The helpers raise ValueError for
degenerate input (a zero rotation axis, a lookat with no direction); callers that know
where the numbers came from turn that into a located error.
"""

from __future__ import annotations

import math

import numpy as np


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{what} needs 3 components, got {a.size}")
    return a


def identity() -> np.ndarray:
    return np.eye(4)


def translate(v) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = _vec3(v, "translate")
    return m


def scale(v) -> np.ndarray:
    """Scale by a number (uniform) or by 3 per-axis factors."""
    s = np.asarray(v, dtype=np.float64).reshape(-1)
    if s.size == 1:
        s = np.repeat(s, 3)
    return np.diag([*_vec3(s, "scale"), 1.0])


def rotate(axis, degrees: float) -> np.ndarray:
    """Right-handed rotation by `degrees` about the unit vector `axis`.

    Like Mitsuba 3 (its Transform.rotate and its `<rotate>`), the axis is used as given,
    not normalised: a longer axis gives the same matrix Mitsuba builds, which is then not
    a rotation. Only a zero axis is refused, as Mitsuba refuses it.
    """
    a = _vec3(axis, "rotation axis")
    if not a.any():
        raise ValueError("rotation axis must not be zero")
    x, y, z = a
    theta = math.radians(degrees)
    s, c = math.sin(theta), math.cos(theta)
    t = 1.0 - c
    m = np.eye(4)
    m[:3, :3] = [[x * x * t + c, x * y * t - z * s, x * z * t + y * s],
                 [y * x * t + z * s, y * y * t + c, y * z * t - x * s],
                 [z * x * t - y * s, z * y * t + x * s, z * z * t + c]]
    return m


def coordinate_system(n) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing the unit vector `n` to an orthonormal basis.

    The branchless construction of Duff et al. (2017), as Dr.Jit's `coordinate_system`
    computes it; Mitsuba takes the first vector as the `up` of a lookat that names none,
    so it is reproduced exactly rather than replaced by any other perpendicular.
    """
    nx, ny, nz = _vec3(n, "normal")
    sign = math.copysign(1.0, nz)
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (np.array([nx * nx * a * sign + 1.0, b * sign, -nx * sign]),
            np.array([b, ny * ny * a + 1.0, -ny]))


def lookat(origin, target, up=None) -> np.ndarray:
    """Mitsuba's look_at: local +z looks from `origin` at `target`, local +y is `up` made
    orthogonal to it and local +x = cross(up, dir) is the image's left.

    A missing or zero `up` is replaced as Mitsuba's scene parser does (see
    coordinate_system).
    """
    o = _vec3(origin, "lookat origin")
    d = _vec3(target, "lookat target") - o
    dist = float(np.linalg.norm(d))
    if not dist > 0.0 or not math.isfinite(dist):
        raise ValueError("lookat origin and target must be distinct finite points")
    d = d / dist
    u = None if up is None else _vec3(up, "lookat up")
    if u is None or not u.any():
        u = coordinate_system(d)[0]
    left = np.cross(u, d)
    ln = float(np.linalg.norm(left))
    if not ln > 0.0 or not math.isfinite(ln):
        raise ValueError("lookat up must not be parallel to the viewing direction")
    left = left / ln
    m = np.eye(4)
    m[:3, 0] = left
    m[:3, 1] = np.cross(d, left)
    m[:3, 2] = d
    m[:3, 3] = o
    return m


def matrix(values) -> np.ndarray:
    """A transform from 16 numbers (4x4) or 9 numbers (3x3 linear part), row-major."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 16:
        m = v.reshape(4, 4).copy()
        if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError("matrix: last row must be 0 0 0 1 (projective transforms "
                             "are not supported)")
        return m
    if v.size == 9:
        m = np.eye(4)
        m[:3, :3] = v.reshape(3, 3)
        return m
    raise ValueError(f"matrix needs 9 or 16 values, got {v.size}")


def transform_points(m: np.ndarray, p) -> np.ndarray:
    """Apply `m` to points, shape (..., 3)."""
    return np.asarray(p, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]


def transform_vectors(m: np.ndarray, v) -> np.ndarray:
    """Apply the linear part of `m` to direction vectors, shape (..., 3)."""
    return np.asarray(v, dtype=np.float64) @ m[:3, :3].T


def transform_normals(m: np.ndarray, n) -> np.ndarray:
    """Apply the inverse transpose of the linear part of `m` to normals, shape (..., 3),
    without renormalising (as Mitsuba's Transform does for Normal3f)."""
    return np.asarray(n, dtype=np.float64) @ np.linalg.inv(m[:3, :3])
