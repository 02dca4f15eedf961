"""The structs the device reads from its buffers, declared once (manylights.renderer.layout:
the numpy dtype and the C typedef of the generated header both come from these fields), and
the conversion of a Scene into them. The wide BVH's two are declared in
manylights.accel.wide_bvh. tests/renderer/test_layouts.py checks every one against the
device's sizeof and offsetof.
"""

from __future__ import annotations

import math

import numpy as np

from manylights.renderer.layout import Struct
from manylights.scene.model import LIGHT_POINT, Lights, Scene, Sensor

F, I = "<f4", "<i4"

LIGHT = Struct("Light", "A light: area (parallelogram, triangle) or point.", [
    ("p", F, (3,), "corner of an area light, position of a point light"),
    ("type", I, (), "LIGHT_*"),
    ("e1", F, (3,), "edges: the light's points are p + a e1 + b e2"),
    ("area", F, (), "0 for a point light"),
    ("e2", F, (3,)),
    ("power", F, (), "emitted power (luminance), for power-proportional choice"),
    ("n", F, (3,), "unit normal, the side an area light emits on"),
    ("pad0", I),
    ("emission", F, (3,), "radiance (area) or intensity (point)"),
    ("pad1", I),
])

MATERIAL = Struct("Material", "A Lambertian BSDF.", [
    ("reflectance", F, (3,)),
    ("twosided", I, (), "1: reflects on both sides"),
])

CAMERA = Struct("Camera", "A pinhole camera (records.camera_record).", [
    ("origin", F, (3,)),
    ("tan_x", F, (), "half-extent of the film at unit distance, right"),
    ("forward", F, (3,)),
    ("tan_y", F, (), "half-extent of the film at unit distance, up"),
    ("right", F, (3,)),
    ("width", I, (), "pixels"),
    ("up", F, (3,)),
    ("height", I, (), "pixels"),
])

ALIAS_ENTRY = Struct("AliasEntry", "Walker/Vose alias table for power-proportional choice, "
                     "built in float64 on the host (manylights.lights.alias).", [
    ("prob", F, (), "probability of keeping this cell rather than taking its alias"),
    ("alias", I),
    ("pmf", F, (), "the light's own selection probability, for pmf(light) in O(1)"),
    ("pad", I),
])

LIGHT_TREE_NODE = Struct(
    "LightTreeNode",
    "A node of the light BVH (Conty Estevez & Kulla 2018, as pbrt-v4's BVHLightSampler; "
    "manylights.lights.tree), 32 bytes; siblings are adjacent, so the two children the descent "
    "evaluates together are one read. The box is quantised in the tree's frame (tree_frame: "
    "origin + q * step, rounded outward: it contains the lights below); the normal cone's axis "
    "is a 16-bit signed-normalised vector and its half-angle is widened by that rounding.", [
        ("lo", "<u2", (3,), "box, lower corner: tree_frame origin + lo * step"),
        ("hi", "<u2", (3,), "box, upper corner"),
        ("w", "<i2", (3,), "normal cone axis times 32767: every light's normal is within "
                           "theta_o of it"),
        ("phi", "<u2", (), "emitted power (luminance) of the lights below: the upper 16 bits "
                           "of a positive float32"),
        ("cos_theta_o", F),
        ("sin_theta_o", F),
        ("child", I, (), "> 0: interior, first child (the second is child + 1); <= 0: leaf, "
                         "light index -child - 1 (-1 for none)"),
    ])

LIGHT_DTYPE = LIGHT.dtype
MATERIAL_DTYPE = MATERIAL.dtype
CAMERA_DTYPE = CAMERA.dtype
ALIAS_DTYPE = ALIAS_ENTRY.dtype
LIGHT_TREE_NODE_DTYPE = LIGHT_TREE_NODE.dtype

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
