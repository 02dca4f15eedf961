"""A float64 reference of the device's node importance (cl/lights/tree_descent.cl's
tree_importance4), for tests."""

from __future__ import annotations

import numpy as np

from manylights.constants import TREE_COS_THETA_E, TREE_IMPORTANCE_MAX, TREE_SIN_SLACK

_F32_MIN = float(np.finfo(np.float32).tiny)


def node_importance(nodes: np.ndarray, p, n) -> np.ndarray:
    """float64 reference of tree_importance4 in cl/lights/tree_descent.cl: the importance of each
    node (LIGHT_TREE_NODE_DTYPE, (K,)) at each shading point p (P, 3) with normal n (P, 3), as
    (P, K); the same formulas, slack and clamps, without float32 rounding."""
    p = np.asarray(p, np.float64).reshape(-1, 1, 3)
    n = np.asarray(n, np.float64).reshape(-1, 1, 3)
    v = p - nodes["centre"].astype(np.float64)                    # (P, K, 3)
    r = nodes["radius"].astype(np.float64)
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
    imp = nodes["phi"].astype(np.float64) * cos_p / d2c * cos_ip
    imp = np.clip(imp, _F32_MIN, TREE_IMPORTANCE_MAX)
    return np.where((cos_p > TREE_COS_THETA_E) & (cos_ip > 0), imp, 0.0)
