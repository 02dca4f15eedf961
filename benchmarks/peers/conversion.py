"""Our parsed Scene in the terms of the peer renderers: pure numpy, no peer imported, so
it is tested where no peer is installed (tests/test_peers.py).

- Camera: a Mitsuba `perspective` sensor (local +z looks, +y up, +x the image's left) as a
  Blender camera (local -z looks, +y up, +x the image's right), its field of view as the
  horizontal angle whatever the scene's fov_axis (the same pinhole: tan of the half-angles
  from manylights.renderer.records.camera_record).
- Geometry: every triangle of the scene in one mesh, a material slot per (material, light)
  pair, so each light keeps its own emission and Cycles sees one emissive triangle per
  triangle light and two per parallelogram, as we do.
- Emission: our area lights emit radiance L (W m^-2 sr^-1) on the side of their normal
  only. A Cycles Emission shader of colour C and strength S emits radiance
  CYCLES_RADIANCE_PER_STRENGTH * C * S, on both sides; the back side is switched off in the
  shader (Backfacing). The factor is measured, not assumed: cycles_peer's `calibrate`
  renders one square light over a white plane in both renderers and returns the ratio of
  the mean pixel values, and the benchmark reports it every run.
- Power, for emitters weighted by power in Mitsuba 3 (`sampling_weight`): area * pi *
  luminance(radiance), with our luminance weights, so Mitsuba's weights are the very
  distribution our `power` estimator samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Rec. 709 luminance weights, as manylights.renderer.records.LUMINANCE (checked equal by the tests).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])

# Radiance (our units) of a Cycles Emission shader of strength 1 and colour 1. Measured by
# cycles_peer.calibrate (Blender 5.0.1, a 0.2 m square light 1 m over a white plane):
# see the benchmark's notes for the value each run measured.
CYCLES_RADIANCE_PER_STRENGTH = 1.0


@dataclass(frozen=True)
class BlenderCamera:
    matrix_world: np.ndarray   # (4, 4): columns right, up, backward (-forward), origin
    angle_x: float             # horizontal field of view, radians (sensor_fit HORIZONTAL)
    width: int
    height: int


def half_angle_tangents(fov_deg: float, fov_axis: str, width: int, height: int) -> tuple[float, float]:
    """tan of the horizontal and vertical half-angles of a Mitsuba perspective sensor
    (the same rule as manylights.renderer.records.camera_record)."""
    t = math.tan(math.radians(fov_deg) / 2.0)
    axis = fov_axis
    if axis == "smaller":
        axis = "x" if width < height else "y"
    elif axis == "larger":
        axis = "x" if width > height else "y"
    if axis == "x":
        return t, t * height / width
    if axis == "y":
        return t * width / height, t
    if axis == "diagonal":
        d = math.hypot(width, height)
        return t * width / d, t * height / d
    raise ValueError(f"unknown fov_axis {fov_axis!r}")


def blender_camera(sensor) -> BlenderCamera:
    """The Blender camera that sees what our `sensor` (manylights.scene.model.Sensor) sees."""
    m = np.asarray(sensor.to_world, np.float64)
    forward = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
    up = m[:3, :3] @ np.array([0.0, 1.0, 0.0])
    left = m[:3, :3] @ np.array([1.0, 0.0, 0.0])
    forward, up, right = (v / np.linalg.norm(v) for v in (forward, up, -left))
    world = np.eye(4)
    world[:3, 0], world[:3, 1], world[:3, 2], world[:3, 3] = right, up, -forward, m[:3, 3]
    tan_x, _ = half_angle_tangents(sensor.fov, sensor.fov_axis, sensor.width, sensor.height)
    return BlenderCamera(world, 2.0 * math.atan(tan_x), sensor.width, sensor.height)


def luxcore_camera(sensor) -> dict:
    """LuxCore's `perspective` camera for our sensor: a look-at frame and the field of view
    (degrees) across the shorter image side, which is the side LuxCore's spans."""
    cam = blender_camera(sensor)
    tan_x, tan_y = half_angle_tangents(sensor.fov, sensor.fov_axis, sensor.width, sensor.height)
    origin = cam.matrix_world[:3, 3]
    # LuxCore's screen window spans [-1, 1] on the shorter side and the aspect ratio on the
    # other; with the default window its image comes out one pixel row off against ours
    # (measured on cornell-36: shifted back a row it matches ours to the noise), so the
    # window is moved a row.
    short = min(tan_x, tan_y)
    wx, wy = tan_x / short, tan_y / short
    row = 2.0 * wy / sensor.height
    return {"origin": origin, "target": origin - cam.matrix_world[:3, 2],
            "up": cam.matrix_world[:3, 1],
            "fov": math.degrees(2.0 * math.atan(short)),
            "screenwindow": (-wx, wx, -wy - row, wy - row)}


def camera_ray(cam: BlenderCamera, px: float, py: float) -> np.ndarray:
    """Unit world direction through film point (px, py) in pixels from the top-left corner,
    for a Blender camera (local -z looks, +x right, +y up): to test the mapping against
    ours without Blender."""
    tan_x = math.tan(cam.angle_x / 2.0)
    tan_y = tan_x * cam.height / cam.width
    x = (2.0 * px / cam.width - 1.0) * tan_x
    y = (1.0 - 2.0 * py / cam.height) * tan_y
    d = cam.matrix_world[:3, :3] @ np.array([x, y, -1.0])
    return d / np.linalg.norm(d)


@dataclass(frozen=True)
class MeshSlots:
    """All triangles as one mesh: vertices (3 per triangle, unshared: flat shading, one
    light per face), faces, and per face the index of its slot; each slot is a
    (material index, light index or -1) pair."""
    vertices: np.ndarray       # (3T, 3) float64
    faces: np.ndarray          # (T, 3) int
    face_slot: np.ndarray      # (T,) int
    slots: list[tuple[int, int]]


def mesh_slots(scene) -> MeshSlots:
    tris = np.asarray(scene.triangles, np.float64)
    t = tris.shape[0]
    keys = np.stack([np.asarray(scene.tri_material, np.int64),
                     np.asarray(scene.tri_light, np.int64)], axis=1)
    uniq, face_slot = np.unique(keys, axis=0, return_inverse=True)
    return MeshSlots(tris.reshape(-1, 3), np.arange(3 * t).reshape(t, 3),
                     face_slot.reshape(-1), [(int(m), int(l)) for m, l in uniq])


def cycles_strength(radiance, radiance_per_strength: float = CYCLES_RADIANCE_PER_STRENGTH):
    """(colour, strength) of the Cycles Emission shader that emits `radiance` (RGB, our
    units): the colour is the radiance over its largest channel (so it stays in [0, 1]),
    the strength carries the magnitude."""
    r = np.asarray(radiance, np.float64)
    peak = float(r.max())
    if not peak > 0:
        return np.zeros(3), 0.0
    return r / peak, peak / radiance_per_strength


def emitter_power(area: float, radiance) -> float:
    """Emitted power of a one-sided Lambertian emitter: area * pi * luminance(radiance)
    (manylights.renderer.records.light_power's rule), Mitsuba's sampling_weight for `power`."""
    return float(area) * math.pi * float(np.asarray(radiance, np.float64) @ LUMINANCE)


def calibration_xml(radiance: float = 10.0, width: int = 64, height: int = 64) -> str:
    """A scene to measure a peer's emission units against ours: one square light (0.5 m,
    radiance `radiance`, facing down) 2 m over a white plane (reflectance 0.8), seen from
    3 m above with a 40-degree field of view, so every visible floor point sees the light
    within 45 degrees of both normals (the emitter hides the middle of the image)."""
    return f"""<scene version="3.0.0">
  <integrator type="direct"/>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <string name="fov_axis" value="x"/>
    <transform name="to_world"><lookat origin="0 3 0.01" target="0 0 0" up="0 0 -1"/></transform>
    <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
    <film type="hdrfilm"><integer name="width" value="{width}"/><integer name="height" value="{height}"/><rfilter type="box"/></film>
  </sensor>
  <bsdf type="diffuse" id="white"><rgb name="reflectance" value="0.8 0.8 0.8"/></bsdf>
  <bsdf type="diffuse" id="black"><rgb name="reflectance" value="0 0 0"/></bsdf>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><scale value="3"/></transform><ref id="white"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><scale value="0.25"/><translate y="2"/></transform>
    <ref id="black"/><emitter type="area"><rgb name="radiance" value="{radiance:g} {radiance:g} {radiance:g}"/></emitter></shape>
</scene>
"""
