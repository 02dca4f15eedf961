"""The viewer's camera: orbit, pan and zoom about a target point, as a Mitsuba `lookat`
(origin, target, up), the Sensor it makes, the device's camera record replaced in place (so a
move recompiles nothing), and the view written back as a scene file's `lookat`.

Image coordinates as everywhere (manylights.selective.maps): x to the right, y down. A camera's
local +z looks, +y is up and +x is the image's left (manylights.renderer.records)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from manylights.errors import ManylightsError
from manylights.scene import transform as tf
from manylights.scene.model import Scene, Sensor

# How close to the up axis an orbit may bring the viewing direction (radians): at the pole
# the lookat's up would be parallel to it.
POLE_MARGIN = 1e-3
MIN_DISTANCE = 1e-6


@dataclass(frozen=True)
class Camera:
    """A lookat: the eye at `origin` looks at `target`, `up` the world's up. `to_world`: the
    matrix the sensor uses (the scene file's own, exactly, until the camera first moves; then
    tf.lookat of the three vectors, as the parser builds a `<lookat>`)."""
    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    moved: bool = False

    @staticmethod
    def of_scene(scene: Scene) -> "Camera":
        """The scene's camera as a lookat whose target is the point on the viewing axis
        nearest the centre of the scene's bounding box (what an orbit turns about)."""
        m = np.asarray(scene.sensor.to_world, np.float64)
        origin = m[:3, 3]
        forward = m[:3, 2] / np.linalg.norm(m[:3, 2])
        up = m[:3, 1] / np.linalg.norm(m[:3, 1])
        if scene.num_triangles:
            centre = 0.5 * (scene.triangles.min(axis=(0, 1)) + scene.triangles.max(axis=(0, 1)))
            dist = float(np.dot(centre - origin, forward))
        else:
            dist = 1.0
        if not dist > MIN_DISTANCE:
            dist = 1.0
        return Camera(_t(origin), _t(origin + dist * forward), _t(up))

    def to_world(self, original: np.ndarray) -> np.ndarray:
        return np.array(original, np.float64) if not self.moved else \
            tf.lookat(self.origin, self.target, self.up)

    def sensor(self, original: Sensor) -> Sensor:
        return replace(original, to_world=self.to_world(original.to_world))

    def _frame(self):
        o, t, up = (np.array(v, np.float64) for v in (self.origin, self.target, self.up))
        d = t - o
        dist = float(np.linalg.norm(d))
        f = d / dist
        right = np.cross(f, up)   # the image's right: -(local +x) = -cross(up, f)
        right /= np.linalg.norm(right)
        return o, t, up / np.linalg.norm(up), f, right, dist

    def orbit(self, yaw: float, pitch: float) -> "Camera":
        """Turn the eye about the target: `yaw` radians about the up axis, `pitch` radians
        about the image's horizontal axis (positive: the eye rises), stopping short of the
        poles."""
        o, t, up, f, right, dist = self._frame()
        back = (o - t) / dist
        back = _rotate(back, up, -yaw)
        elevation = math.asin(max(-1.0, min(1.0, float(np.dot(back, up)))))
        limit = math.pi / 2 - POLE_MARGIN
        new_elev = max(-limit, min(limit, elevation + pitch))
        axis = np.cross(up, back)
        n = np.linalg.norm(axis)
        if n > 0:
            back = _rotate(back, axis / n, -(new_elev - elevation))
        return replace(self, origin=_t(t + dist * back), moved=True)

    def pan(self, dx: float, dy: float, tan_half_height: float) -> "Camera":
        """Move eye and target together by (dx, dy) image heights (x right, y down), scaled
        so that a point at the target's depth follows the mouse."""
        o, t, up, f, right, dist = self._frame()
        cam_up = np.cross(right, f)
        s = 2.0 * dist * tan_half_height
        shift = (-dx * right + dy * cam_up) * s
        return replace(self, origin=_t(o + shift), target=_t(t + shift), moved=True)

    def zoom(self, factor: float) -> "Camera":
        """Move the eye toward the target (factor < 1) or away from it (factor > 1)."""
        o, t, up, f, right, dist = self._frame()
        new = max(dist * factor, MIN_DISTANCE)
        return replace(self, origin=_t(t - f * new), moved=True)

    def lookat_xml(self) -> str:
        """The `<transform name="to_world">` of a scene file's sensor for this camera; the
        numbers are written exactly (repr), so the file parses to this very matrix."""
        def v(x):
            return " ".join(repr(float(c)) for c in x)
        return (f'<transform name="to_world"><lookat origin="{v(self.origin)}" '
                f'target="{v(self.target)}" up="{v(self.up)}"/></transform>')

    def record(self) -> dict:
        return {"origin": list(self.origin), "target": list(self.target), "up": list(self.up),
                "moved": self.moved, "xml": self.lookat_xml()}


def _t(v) -> tuple[float, float, float]:
    return tuple(float(c) for c in v)


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of `v` about the unit `axis`."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * np.dot(axis, v) * (1.0 - c)


def tan_half_height(sensor: Sensor) -> float:
    """tan of half the vertical field of view (what a pan scales by)."""
    from manylights.renderer.records import camera_record
    return float(camera_record(sensor)["tan_y"][0])


def upload_camera(device_scene, renderers, sensor: Sensor) -> None:
    """Point `device_scene` and each of `renderers` (made from it) at a new camera record for
    `sensor`: the programs read the camera from a buffer, so nothing recompiles. The scene's
    sensor becomes `sensor` too, so that what reads it agrees with what renders."""
    import pyopencl as cl
    from manylights.renderer.records import camera_record
    rec = np.ascontiguousarray(camera_record(sensor))
    buf = cl.Buffer(device_scene.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                    hostbuf=rec)
    device_scene.scene.sensor = sensor
    device_scene.buffers["camera"] = buf
    for r in renderers:
        r.buffers["camera"] = buf


_SENSOR = re.compile(r"<sensor\b[^>]*>.*?</sensor\s*>", re.S)
_SENSOR_OPEN = re.compile(r"<sensor\b[^>]*>")
_TO_WORLD = re.compile(r"<transform\s+name\s*=\s*([\"'])to_world\1\s*>.*?</transform\s*>", re.S)


def scene_with_camera(text: str, camera: Camera, where: str = "scene") -> str:
    """The scene file `text` with its sensor's to_world replaced by the camera's lookat
    (added after the sensor's opening tag where it had none); everything else unchanged."""
    m = _SENSOR.search(text)
    if m is None:
        raise ManylightsError(f"{where}: no <sensor> element to put the view into")
    block = m.group(0)
    new, n = _TO_WORLD.subn(lambda _: camera.lookat_xml(), block, count=1)
    if n == 0:
        head = _SENSOR_OPEN.match(block)
        new = block[:head.end()] + "\n    " + camera.lookat_xml() + block[head.end():]
    return text[:m.start()] + new + text[m.end():]


def write_view(scene_path: Path, camera: Camera, out: Path) -> Path:
    """Write the scene file with this camera to `out` (meant to lie beside it, so that its
    relative paths still resolve)."""
    from manylights.renderer.output import atomic_path
    text = Path(scene_path).read_text(encoding="utf-8")
    new = scene_with_camera(text, camera, str(scene_path))
    with atomic_path(out) as tmp:
        Path(tmp).write_text(new, encoding="utf-8")
    return Path(out)
