"""The scene as data: numpy arrays a parser fills and the device buffers are built from.

Conventions (those of Mitsuba 3, so one file renders the same here and there):
- a triangle's geometric normal is cross(v1 - v0, v2 - v0), normalised;
- an area light emits on the side of its normal only; a diffuse BSDF reflects on the
  side of its normal only unless it is two-sided; every shape occludes from both sides;
- an area light is a parallelogram (a `rectangle`, a face of a `cube`) or a triangle (one
  per triangle of an emissive mesh); its points are p + a e1 + b e2 with (a, b) in the
  unit square (parallelogram) or a + b <= 1 (triangle); its normal is cross(e1, e2).
Host values stay float64; the device gets float32 copies.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from manylights.constants import LIGHT_PARALLELOGRAM, LIGHT_POINT, LIGHT_TRIANGLE

LIGHT_TYPE_NAMES = {LIGHT_PARALLELOGRAM: "parallelogram", LIGHT_TRIANGLE: "triangle",
                    LIGHT_POINT: "point"}


@dataclass
class Material:
    """A Lambertian BSDF."""
    reflectance: np.ndarray  # (3,) float64, in [0, 1]
    twosided: bool = False
    name: str | None = None


@dataclass
class Lights:
    """Every light of the scene, one row each (structure of arrays, float64)."""
    type: np.ndarray      # (N,) int32, one of LIGHT_*
    p: np.ndarray         # (N, 3) corner (area) or position (point)
    e1: np.ndarray        # (N, 3) first edge (area); zero for points
    e2: np.ndarray        # (N, 3) second edge (area); zero for points
    emission: np.ndarray  # (N, 3) radiance (area, W m^-2 sr^-1) or intensity (point, W sr^-1)

    @staticmethod
    def empty() -> "Lights":
        z3 = np.zeros((0, 3))
        return Lights(np.zeros(0, np.int32), z3, z3.copy(), z3.copy(), z3.copy())

    def __len__(self) -> int:
        return int(self.type.shape[0])

    @property
    def area(self) -> np.ndarray:
        """(N,) area of each light; 0 for point lights."""
        a = np.linalg.norm(np.cross(self.e1, self.e2), axis=1)
        return np.where(self.type == LIGHT_TRIANGLE, 0.5 * a,
                        np.where(self.type == LIGHT_PARALLELOGRAM, a, 0.0))

    @property
    def normal(self) -> np.ndarray:
        """(N, 3) unit normal of area lights (the side they emit on); zero for points."""
        n = np.cross(self.e1, self.e2)
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)

    def present_types(self) -> set[int]:
        return {int(t) for t in np.unique(self.type)}


@dataclass
class Sensor:
    """A pinhole (`perspective`) camera with a box-filtered film."""
    to_world: np.ndarray   # (4, 4) float64; camera looks along local +z, local +x is image left
    fov: float             # degrees
    fov_axis: str          # 'x', 'y', 'diagonal', 'smaller' or 'larger'
    width: int
    height: int
    spp: int


@dataclass
class Scene:
    path: str | None
    sensor: Sensor
    integrator: str = "direct"   # 'direct' or 'path'
    max_depth: int = -1          # Mitsuba's convention: -1 is unbounded, 2 is direct light
    hide_emitters: bool = False
    materials: list[Material] = field(default_factory=list)
    triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))  # (T, 3, 3)
    tri_material: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))  # (T,)
    tri_light: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))  # (T,), -1: none
    lights: Lights = field(default_factory=Lights.empty)
    skipped_degenerate: int = 0   # zero-area triangles dropped while loading (counted, reported)

    @property
    def num_triangles(self) -> int:
        return int(self.triangles.shape[0])
