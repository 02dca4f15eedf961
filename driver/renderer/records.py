"""numpy mirrors of the structs in cl/types.cl, and the conversion of a Scene into them.

tests/test_layouts.py checks every dtype here against the device's sizeof and offsetof.
"""

from __future__ import annotations

import math

import numpy as np

from manylights.scene.model import LIGHT_POINT, Lights, Scene, Sensor
from manylights.accel.wide_bvh import TRIANGLE_PACKET_DTYPE, WIDE_BVH_NODE_DTYPE

LIGHT_DTYPE = np.dtype([("p", "<f4", (3,)), ("type", "<i4"),
                        ("e1", "<f4", (3,)), ("area", "<f4"),
                        ("e2", "<f4", (3,)), ("power", "<f4"),
                        ("n", "<f4", (3,)), ("pad0", "<i4"),
                        ("emission", "<f4", (3,)), ("pad1", "<i4")])

MATERIAL_DTYPE = np.dtype([("reflectance", "<f4", (3,)), ("twosided", "<i4")])

CAMERA_DTYPE = np.dtype([("origin", "<f4", (3,)), ("tan_x", "<f4"),
                         ("forward", "<f4", (3,)), ("tan_y", "<f4"),
                         ("right", "<f4", (3,)), ("width", "<i4"),
                         ("up", "<f4", (3,)), ("height", "<i4")])

ALIAS_DTYPE = np.dtype([("prob", "<f4"), ("alias", "<i4"), ("pmf", "<f4"), ("pad", "<i4")])

LIGHT_TREE_NODE_DTYPE = np.dtype([("centre", "<f4", (3,)), ("radius", "<f4"),
                                  ("w", "<f4", (3,)), ("phi", "<f4"),
                                  ("cos_theta_o", "<f4"), ("sin_theta_o", "<f4"),
                                  ("child", "<i4"), ("is_leaf", "<i4")])

# struct name in cl/types.cl -> dtype, for the layout test
STRUCTS = {"WideBVHNode": WIDE_BVH_NODE_DTYPE, "TrianglePacket": TRIANGLE_PACKET_DTYPE,
           "Light": LIGHT_DTYPE, "Material": MATERIAL_DTYPE,
           "Camera": CAMERA_DTYPE, "AliasEntry": ALIAS_DTYPE,
           "LightTreeNode": LIGHT_TREE_NODE_DTYPE}

# Rec. 709 luminance weights, for a light's power as one number.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def light_power(lights: Lights) -> np.ndarray:
    """(N,) emitted power in float64: area * pi * luminance(radiance) for area lights
    (one-sided Lambertian emitters), 4 pi * luminance(intensity) for point lights."""
    lum = lights.emission @ LUMINANCE
    return np.where(lights.type == LIGHT_POINT, 4.0 * math.pi * lum, lights.area * math.pi * lum)


def light_records(lights: Lights) -> np.ndarray:
    rec = np.zeros(max(len(lights), 1), LIGHT_DTYPE)  # never a zero-size buffer
    n = len(lights)
    rec["p"][:n] = lights.p
    rec["type"][:n] = lights.type
    rec["e1"][:n] = lights.e1
    rec["e2"][:n] = lights.e2
    rec["area"][:n] = lights.area
    rec["power"][:n] = light_power(lights)
    rec["n"][:n] = lights.normal
    rec["emission"][:n] = lights.emission
    return rec


def material_records(scene: Scene) -> np.ndarray:
    rec = np.zeros(max(len(scene.materials), 1), MATERIAL_DTYPE)
    for i, m in enumerate(scene.materials):
        rec[i]["reflectance"] = m.reflectance
        rec[i]["twosided"] = int(m.twosided)
    return rec


def camera_record(sensor: Sensor) -> np.ndarray:
    """The pinhole camera of a Mitsuba `perspective` sensor: local +z looks, local +y is up,
    local +x is the image's left (so the image's right is -x)."""
    m = np.asarray(sensor.to_world, np.float64)
    origin = m[:3, 3]
    forward = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
    up = m[:3, :3] @ np.array([0.0, 1.0, 0.0])
    left = m[:3, :3] @ np.array([1.0, 0.0, 0.0])
    # Scale in to_world must not change the field of view: only directions matter.
    forward, up, right = (v / np.linalg.norm(v) for v in (forward, up, -left))
    w, h = sensor.width, sensor.height
    t = math.tan(math.radians(sensor.fov) / 2.0)
    axis = sensor.fov_axis
    if axis == "smaller":
        axis = "x" if w < h else "y"
    elif axis == "larger":
        axis = "x" if w > h else "y"
    if axis == "x":
        tan_x, tan_y = t, t * h / w
    elif axis == "y":
        tan_x, tan_y = t * w / h, t
    else:  # diagonal
        d = math.hypot(w, h)
        tan_x, tan_y = t * w / d, t * h / d
    rec = np.zeros(1, CAMERA_DTYPE)
    rec["origin"] = origin
    rec["forward"] = forward
    rec["up"] = up
    rec["right"] = right
    rec["tan_x"] = tan_x
    rec["tan_y"] = tan_y
    rec["width"] = w
    rec["height"] = h
    return rec
