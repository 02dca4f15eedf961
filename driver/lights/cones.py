"""Direction cones of the light tree (manylights.lights.tree): pbrt-v4's DirectionCone Union
and the orientation measure M_omega the builder's split cost uses, vectorised."""

from __future__ import annotations

import math

import numpy as np

THETA_E = 0.5 * math.pi                 # every light here emits over pi/2 beyond its cone

# ---------------------------------------------------------------------------------------------
# Cones (component-first arrays: directions (3, ...), half-angles (...); a negative half-angle
# is the empty cone).

def _norm(v):
    return np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _cross(a, b):
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def cone_union(wa, ta, wb, tb):
    """pbrt-v4's DirectionCone Union of cones (wa, ta) and (wb, tb), vectorised: the smaller
    cone if one contains the other, else the cone of half-angle (ta + d + tb) / 2 (d the
    angle between the axes) whose axis is wa turned towards wb by that minus ta; the whole
    sphere (axis +z, pi) when that reaches pi or the axes are (anti)parallel. Half-angles are
    radians in [0, pi]; negative means empty. Returns (w (3, ...), theta (...))."""
    wa, wb = np.asarray(wa, np.float64), np.asarray(wb, np.float64)
    ta, tb = np.asarray(ta, np.float64), np.asarray(tb, np.float64)
    c = np.clip(wa[0] * wb[0] + wa[1] * wb[1] + wa[2] * wb[2], -1.0, 1.0)
    sd = _norm(_cross(wa, wb))
    d = np.arctan2(sd, c)
    to = 0.5 * (ta + d + tb)
    tr = to - ta
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.sin(tr) / sd                       # w = wa cos tr + (wb - wa cos d) sin tr / sin d
        g = np.cos(tr) - c * f
        w = wa * g + wb * f
        w = w / _norm(w)
    full = (to >= math.pi) | (sd == 0.0)
    z = np.zeros_like(w)
    z[2] = 1.0
    w = np.where(full, z, w)
    t = np.where(full, math.pi, to)
    b_in_a = np.minimum(d + tb, math.pi) <= ta
    a_in_b = np.minimum(d + ta, math.pi) <= tb
    w = np.where(a_in_b, wb, w)
    t = np.where(a_in_b, tb, t)
    w = np.where(b_in_a, wa, w)
    t = np.where(b_in_a, ta, t)
    b_empty, a_empty = tb < 0, ta < 0
    w = np.where(b_empty, wa, w)
    t = np.where(b_empty, ta, t)
    w = np.where(a_empty, wb, w)
    t = np.where(a_empty, tb, t)
    return w, t


def m_omega(theta_o, theta_e=THETA_E):
    """pbrt's orientation measure of a normal cone (theta_o) with emission spread theta_e."""
    theta_o = np.asarray(theta_o, np.float64)
    theta_w = np.minimum(theta_o + theta_e, math.pi)
    co, so = np.cos(theta_o), np.sin(theta_o)
    return (2.0 * math.pi * (1.0 - co)
            + 0.5 * math.pi * (2.0 * theta_w * so - np.cos(theta_o - 2.0 * theta_w)
                               - 2.0 * theta_o * so + co))


def _m_omega_estimate(r, theta_max=None):
    """m_omega (theta_e = pi/2) of the estimated normal cone of a set of lights (float64):
    half-angle theta = max(arccos r, theta_max), r the length of their mean normal. With
    theta_e = pi/2 pbrt's formula is 2 pi - pi cos + pi^2/2 sin for theta <= pi/2 and
    2 pi (1 - cos) + pi (pi - theta) sin beyond."""
    pi = math.pi
    s = np.sqrt(np.maximum(1.0 - r * r, 0.0))
    m = 2.0 * pi - pi * r + 0.5 * pi * pi * s
    if theta_max is not None:
        wider = np.cos(theta_max) < r
        if wider.any():
            t = theta_max[wider].astype(np.float64)
            ct, st = np.cos(t), np.sin(t)
            m[wider] = np.where(t <= 0.5 * pi, 2.0 * pi - pi * ct + 0.5 * pi * pi * st,
                                2.0 * pi * (1.0 - ct) + pi * (pi - t) * st)
    return m
