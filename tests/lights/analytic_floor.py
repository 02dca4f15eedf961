"""The exact image of tests/data/floor-quads-points.xml: a diffuse floor lit by parallelogram
and point lights that every floor point sees whole, rendered by the `direct` integrator with a
box pixel filter.

A floor point x with albedo rho reflects rho / pi times its irradiance,
- from a parallelogram of radiance L (Lambert's polygon formula, exact for any polygon above
  the horizon of x and facing it): E = L / 2 |sum_i theta_i n . unit(r_i x r_(i+1))|, with r_i
  the unit vectors from x to the corners and theta_i the angle between r_i and r_(i+1);
- from a point light of intensity I at distance d: E = I cos / d^2.
A pixel's expectation is the mean of that radiance over the pixel's square on the film (the box
filter jitters the film position uniformly), here by Gauss-Legendre quadrature: the radiance is
smooth on the floor, and 6 x 6 nodes agree with 8 x 8 to 1e-8 relative.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from manylights.renderer.records import camera_record
from manylights.scene.model import LIGHT_PARALLELOGRAM, LIGHT_POINT, Scene

SCENE = Path(__file__).resolve().parents[1] / "data" / "floor-quads-points.xml"
FLOOR_NORMAL = np.array([0.0, 1.0, 0.0])


def polygon_form_factor(x: np.ndarray, corners: np.ndarray, n=FLOOR_NORMAL) -> np.ndarray:
    """(P,) irradiance at points x (P, 3) with normal n from a polygon (V, 3) of unit radiance
    that lies wholly above their horizon and faces them (Lambert's formula)."""
    r = corners[None, :, :] - x[:, None, :]
    r /= np.linalg.norm(r, axis=2, keepdims=True)
    r_next = np.roll(r, -1, axis=1)
    theta = np.arccos(np.clip((r * r_next).sum(2), -1.0, 1.0))
    g = np.cross(r, r_next)
    g /= np.linalg.norm(g, axis=2, keepdims=True)
    return 0.5 * np.abs((theta * (g @ n)).sum(1))


def floor_irradiance(scene: Scene, x: np.ndarray) -> np.ndarray:
    """(P, 3) irradiance at floor points x (P, 3) from every light of `scene`, none occluded."""
    L = scene.lights
    E = np.zeros((x.shape[0], 3))
    for i in range(len(L)):
        if L.type[i] == LIGHT_PARALLELOGRAM:
            p, e1, e2 = L.p[i], L.e1[i], L.e2[i]
            # The floor is on the emitting side of every light (checked, not assumed).
            assert np.all((x - p) @ L.normal[i] > 0)
            E += polygon_form_factor(x, np.array([p, p + e1, p + e1 + e2, p + e2]))[:, None] \
                * L.emission[i]
        elif L.type[i] == LIGHT_POINT:
            v = L.p[i] - x
            d2 = (v * v).sum(1)
            cos = (v @ FLOOR_NORMAL) / np.sqrt(d2)
            assert np.all(cos > 0)
            E += (cos / d2)[:, None] * L.emission[i]
        else:
            raise ValueError("the closed form covers parallelogram and point lights only")
    return E


def analytic_image(scene: Scene, nodes: int = 6) -> np.ndarray:
    """(H, W, 3) expected pixel values of the floor scene (float64)."""
    cam = camera_record(scene.sensor)[0]
    w, h = int(cam["width"]), int(cam["height"])
    g, wt = np.polynomial.legendre.leggauss(nodes)
    g, wt = 0.5 * (g + 1.0), 0.5 * wt                 # on [0, 1], weights summing to 1
    fx = (np.arange(w)[:, None] + g[None, :]).ravel()   # (W * nodes,) film x in pixels
    fy = (np.arange(h)[:, None] + g[None, :]).ravel()
    sx = (2.0 * fx / w - 1.0) * float(cam["tan_x"])
    sy = (1.0 - 2.0 * fy / h) * float(cam["tan_y"])
    o = cam["origin"].astype(np.float64)
    f, right, up = (cam[k].astype(np.float64) for k in ("forward", "right", "up"))
    d = f + sx[None, :, None] * right + sy[:, None, None] * up     # (H n, W n, 3), unnormalised
    assert np.all(d[..., 1] < 0), "every camera ray must point down at the floor"
    t = -o[1] / d[..., 1]
    x = o + t[..., None] * d
    half = 20.0                                   # the floor's half-size in the scene file
    assert np.all(np.abs(x[..., [0, 2]]) < half)
    floor = next(m for m in scene.materials if m.name == "floor")
    radiance = floor.reflectance / np.pi * floor_irradiance(scene, x.reshape(-1, 3))
    radiance = radiance.reshape(h, nodes, w, nodes, 3)
    return np.einsum("aibjc,i,j->abc", radiance, wt, wt)
