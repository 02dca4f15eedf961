"""A float64 reference of the device's node importance (cl/lights/tree_descent.cl's
tree_importance4), for tests."""

from __future__ import annotations

import numpy as np

from manylights.constants import (TREE_COS_THETA_E, TREE_IMPORTANCE_MAX, TREE_PLANE_SLACK,
                                  TREE_SIN_SLACK)

_F32_MIN = float(np.finfo(np.float32).tiny)


def node_importance(nodes: np.ndarray, p, n, magnitude: float) -> np.ndarray:
    """float64 reference of tree_importance4 in cl/lights/tree_descent.cl: the importance of each
    node (decoded, manylights.lights.tree_nodes.DECODED_DTYPE, (K,)) at each shading point p
    (P, 3) with normal n (P, 3), as (P, K); `magnitude`: the tree frame's coordinate magnitude.
    The same formulas, slack and clamps, without float32 rounding."""
    p = np.asarray(p, np.float64).reshape(-1, 1, 3)
    n = np.asarray(n, np.float64).reshape(-1, 1, 3)
    lo = nodes["lo"].astype(np.float64)
    hi = nodes["hi"].astype(np.float64)
    centre = 0.5 * (lo + hi)
    ext = 0.5 * (hi - lo)
    r = np.linalg.norm(ext, axis=-1) * (1.0 + 2.0**-20) + magnitude * 2.0**-21
    v = p - centre                                                # (P, K, 3)
    d2 = np.einsum("...i,...i->...", v, v)
    d2c = np.maximum(np.maximum(d2, r), _F32_MIN)
    d = np.sqrt(d2)
    outside = r < d
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_d = np.where(d > 0, 1.0 / d, 0.0)
        sin_b = np.where(outside, np.minimum(r * inv_d + TREE_SIN_SLACK, 1.0), 0.0)
    cos_b = np.where(outside, np.sqrt(np.maximum((1 - sin_b) * (1 + sin_b), 0.0)), -1.0)

    def sub(sa, ca, sb, cb):
        c = np.where(ca > cb, 1.0, ca * cb + sa * sb)
        s = np.where(ca > cb, 0.0, sa * cb - ca * sb)
        return c, s

    w = nodes["w"].astype(np.float64)
    cos_o = nodes["cos_theta_o"].astype(np.float64)
    sin_o = nodes["sin_theta_o"].astype(np.float64)
    cos_w = np.einsum("...i,...i->...", w, v) * inv_d
    sin_w = np.linalg.norm(np.cross(w, v), axis=-1) * inv_d
    cos_x, sin_x = sub(sin_w, cos_w, sin_o, cos_o)
    cos_p, _ = sub(sin_x, cos_x, sin_b, cos_b)
    cos_i = -np.einsum("...i,...i->...", n, v) * inv_d
    sin_i = np.linalg.norm(np.cross(n, v), axis=-1) * inv_d
    cos_ip, _ = sub(sin_i, cos_i, sin_b, cos_b)

    # The box tests: the box behind p's tangent plane, p behind every light's emitting side.
    slack = TREE_PLANE_SLACK * np.maximum(np.abs(p).max(axis=-1), magnitude)     # (P, 1)
    dl, dh = lo - p, hi - p                                       # (P, K, 3)
    above = np.maximum(n * dl, n * dh).sum(axis=-1)
    front = np.maximum(-w * dl, -w * dh).sum(axis=-1)
    behind = (cos_o >= 0) & (front + (d + r) * sin_o <= -slack)

    imp = nodes["phi"].astype(np.float64) * cos_p / d2c * cos_ip
    imp = np.clip(imp, _F32_MIN, TREE_IMPORTANCE_MAX)
    keep = (cos_p > TREE_COS_THETA_E) & (cos_ip > 0) & (above > -slack) & ~behind
    return np.where(keep, imp, 0.0)
