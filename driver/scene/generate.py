"""Procedural many-light scenes, written as Mitsuba 3 XML (so Mitsuba renders them too).

A floor with a few boxes under N small square area lights, facing down with a random tilt,
their powers log-uniform over `decades`; a share of them is enclosed in a closed box (every
shape occludes from both sides), so their light never leaves it: what an unoccluded-power or
unoccluded-contribution estimator spends on them is wasted.

Two layouts of the lights (`layout`):
- "volume": scattered through the volume y in [0.6, 2.5] above the floor, tilted by up to 30
  degrees, the camera above and behind them, so camera rays and shadow rays cross the cloud
  of lights: a ray's traversal visits more BVH nodes as N grows, whatever the estimator;
- "ceiling": a hall lit by fixtures, in a thin layer (centres 0.1 deep) just under a ceiling at
  y = 3, tilted by up to 10 degrees, the camera under the layer looking down at the floor and
  boxes (every pixel of a 4:3 film sees the floor or a box), so rays meet light geometry only
  where a shadow ray ends on its light or a BSDF ray crosses the thin layer. The lights must
  fit under the ceiling: their total area at most its area, (2 extent)^2 (with side 0.05, up
  to 25,600 lights); beyond, give `total_light_area`, which is what this layout is meant for.
Both layouts draw the same random numbers in the same order, so for one seed the lights have
the same x, z, powers, tints and enclosures; only their heights and tilts differ.

Either layout can write its lights as XML elements, one `<shape type="rectangle">` each, or
(many_lights_mesh, `--lights-as-mesh`) as the triangles of a few binary PLY meshes, one per
level of radiance, which load far faster a light: the form for 10^5 to 10^6 lights.

A third layout, "rooms" (manylights.scene.rooms), is a floor of rooms joined by doorways, where
most lights near a point are behind a wall; `manylights generate --layout rooms` writes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from manylights.errors import ManylightsError

LAYOUTS = ("volume", "ceiling")
CEILING_HEIGHT = 3.0      # the ceiling layout's ceiling plane, y
CEILING_LAYER = 0.1       # depth of the layer of light centres under it
CEILING_GAP = 0.01        # clearance between the ceiling and the highest point of a light or box
CEILING_TILT = 10.0       # the ceiling layout's largest tilt from straight down, degrees
VOLUME_HEIGHTS = (0.6, 2.5)
VOLUME_TILT = 30.0


@dataclass(frozen=True)
class ManyLightsSpec:
    lights: int = 1000
    decades: float = 4.0          # light powers spread over this many decades
    light_size: float = 0.05      # side of each square light
    occluded: float = 0.0         # share of lights enclosed in a box
    seed: int = 0
    width: int = 128
    height: int = 96
    spp: int = 16
    extent: float = 4.0           # lights and floor span [-extent, extent] in x and z
    # When set, the lights' side is sqrt(total_light_area / lights) instead of light_size: the
    # same total area (and, as always, the same total power) whatever N, so that the density
    # of light geometry in the scene does not grow with N (scaling benchmarks).
    total_light_area: float | None = None
    layout: str = "volume"        # "volume" or "ceiling" (see the module docstring)

    @property
    def side(self) -> float:
        """The side of each square light."""
        if self.total_light_area is None:
            return self.light_size
        return math.sqrt(self.total_light_area / self.lights)

    def validate(self) -> "ManyLightsSpec":
        if not 1 <= self.lights <= 1_000_000:
            raise ManylightsError(f"lights must be in 1..10^6 (got {self.lights})")
        if not (0 <= self.decades <= 30 and math.isfinite(self.decades)):
            raise ManylightsError(f"decades must be in 0..30 (got {self.decades})")
        if self.total_light_area is not None and not (
                math.isfinite(self.total_light_area) and self.total_light_area > 0):
            raise ManylightsError(
                f"total light area must be positive (got {self.total_light_area})")
        if not (0 < self.side < self.extent):
            raise ManylightsError(f"light size must be in (0, {self.extent}) (got {self.side})")
        if not 0 <= self.occluded <= 1:
            raise ManylightsError(f"occluded share must be in 0..1 (got {self.occluded})")
        if self.layout not in LAYOUTS:
            raise ManylightsError(
                f"layout must be one of {', '.join(LAYOUTS)} (got {self.layout!r})")
        ceiling_area = (2 * self.extent) ** 2
        if self.layout == "ceiling" and self.lights * self.side ** 2 > ceiling_area:
            raise ManylightsError(
                f"ceiling layout: {self.lights} lights of side {self.side:g} (area "
                f"{self.lights * self.side ** 2:g}) do not fit under the ceiling (area "
                f"{ceiling_area:g}); give a total light area")
        return self

    def light_heights(self) -> tuple[float, float]:
        """The range of the lights' centres' y. Under the ceiling, the layer sits low enough
        that no light corner (at most half * sqrt(2) * sin(tilt) above its centre) nor
        enclosing box (1.5 half above it) reaches the ceiling."""
        if self.layout == "volume":
            return VOLUME_HEIGHTS
        top = CEILING_HEIGHT - CEILING_GAP - 0.75 * self.side
        return top - CEILING_LAYER, top

    @property
    def max_tilt(self) -> float:
        """The largest angle, in degrees, between a light's normal and straight down."""
        return VOLUME_TILT if self.layout == "volume" else CEILING_TILT


def _matrix(m: np.ndarray) -> str:
    return " ".join(f"{v:.9g}" for v in m.reshape(-1))


def _rotation_to(n: np.ndarray) -> np.ndarray:
    """A rotation taking +z to the unit vector n (columns: tangent, bitangent, n)."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t = np.cross(a, n)
    t /= np.linalg.norm(t)
    return np.stack([t, np.cross(n, t), n], axis=1)


@dataclass(frozen=True)
class DrawnLights:
    """A spec's lights, drawn: one row each (float64)."""
    centres: np.ndarray    # (N, 3)
    normals: np.ndarray    # (N, 3) unit, facing down
    radiance: np.ndarray   # (N, 3) of the square light of side spec.side
    occluded: np.ndarray   # (N,) bool: enclosed in a box
    decade: np.ndarray     # (N,) log10 of the power's scale, in [0, spec.decades]


def draw_lights(spec: ManyLightsSpec) -> DrawnLights:
    spec.validate()
    rng = np.random.default_rng(spec.seed)
    n, e = spec.lights, spec.extent
    centres = np.column_stack([rng.uniform(-e, e, n), rng.uniform(*spec.light_heights(), n),
                               rng.uniform(-e, e, n)])
    # Facing down, tilted by up to max_tilt.
    tilt = np.radians(rng.uniform(0, spec.max_tilt, n))
    azim = rng.uniform(0, 2 * math.pi, n)
    normals = np.column_stack([np.sin(tilt) * np.cos(azim), -np.cos(tilt),
                               np.sin(tilt) * np.sin(azim)])
    # Radiance log-uniform over the decades, a warm-to-cool tint per light; normalised so the
    # total power (sum of pi A L) is about 60 whatever N and the size: a floor irradiance of ~1.
    decade = rng.uniform(0, spec.decades, n)
    scale = 10.0 ** decade
    scale *= 20.0 / (scale.sum() * spec.side ** 2)
    tint = rng.uniform(0.6, 1.0, (n, 3))
    radiance = scale[:, None] * tint
    occluded = rng.random(n) < spec.occluded
    return DrawnLights(centres, normals, radiance, occluded, decade)


def scene_head(spec: ManyLightsSpec, enclosed: int) -> list[str]:
    """The XML lines before the lights: the sensor, the materials (`black` for the lights and
    their enclosures), the floor (and ceiling) and the three boxes."""
    n, e = spec.lights, spec.extent
    if spec.layout == "volume":   # above and behind the cloud of lights
        layout_note = ""
        eye, target = f"0 {e * 1.1:.6g} {e * 1.9:.6g}", "0 0.3 0"
    else:   # under the layer, pitched down ~35 degrees so that the frame (4:3) is all floor
        layout_note = f", under a ceiling at y {CEILING_HEIGHT:g}"
        eye, target = f"0 2.2 {e:.6g}", f"0 0 {e * 0.2:.6g}"

    out = ['<scene version="3.0.0">',
           f'  <!-- manylights generate: {n} lights, {spec.decades:g} decades of power, '
           f'size {spec.side:g}, {enclosed} enclosed (seed {spec.seed}){layout_note} -->',
           '  <default name="hide_emitters" value="false"/>',
           '  <integrator type="direct"><boolean name="hide_emitters" value="$hide_emitters"/></integrator>',
           '  <sensor type="perspective">',
           '    <float name="fov" value="55"/>',
           '    <string name="fov_axis" value="x"/>',
           f'    <transform name="to_world"><lookat origin="{eye}" '
           f'target="{target}" up="0 1 0"/></transform>',
           f'    <sampler type="independent"><integer name="sample_count" value="{spec.spp}"/></sampler>',
           f'    <film type="hdrfilm"><integer name="width" value="{spec.width}"/>'
           f'<integer name="height" value="{spec.height}"/><rfilter type="box"/></film>',
           '  </sensor>',
           '  <bsdf type="diffuse" id="floor"><rgb name="reflectance" value="0.7 0.7 0.7"/></bsdf>',
           '  <bsdf type="diffuse" id="box"><rgb name="reflectance" value="0.6 0.45 0.3"/></bsdf>',
           '  <bsdf type="diffuse" id="black"><rgb name="reflectance" value="0 0 0"/></bsdf>',
           f'  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/>'
           f'<scale value="{e * 1.5:.6g}"/></transform><ref id="floor"/></shape>']
    if spec.layout == "ceiling":   # the floor's material, facing down, lit only by bounces
        out.append(f'  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/>'
                   f'<scale value="{e * 1.5:.6g}"/><translate y="{CEILING_HEIGHT:g}"/></transform>'
                   f'<ref id="floor"/></shape>')
    for cx, cz, s in ((-1.2, 0.4, 0.5), (1.0, -0.8, 0.35), (0.2, 1.5, 0.25)):
        out.append(f'  <shape type="cube"><transform name="to_world"><scale value="{s}"/>'
                   f'<translate x="{cx}" y="{s}" z="{cz}"/></transform><ref id="box"/></shape>')
    return out


def many_lights_xml(spec: ManyLightsSpec) -> str:
    drawn = draw_lights(spec)
    centres, normals, radiance, occluded = (drawn.centres, drawn.normals, drawn.radiance,
                                            drawn.occluded)
    out = scene_head(spec, int(occluded.sum()))
    half = spec.side / 2
    for i in range(spec.lights):
        m = np.eye(4)
        m[:3, :3] = _rotation_to(normals[i]) * half
        m[:3, 3] = centres[i]
        r = radiance[i]
        out.append(f'  <shape type="rectangle"><transform name="to_world"><matrix value="{_matrix(m)}"/>'
                   f'</transform><ref id="black"/><emitter type="area"><rgb name="radiance" '
                   f'value="{r[0]:.6g} {r[1]:.6g} {r[2]:.6g}"/></emitter></shape>')
        if occluded[i]:
            c = centres[i]
            out.append(f'  <shape type="cube"><transform name="to_world"><scale value="{half * 1.5:.6g}"/>'
                       f'<translate x="{c[0]:.9g}" y="{c[1]:.9g}" z="{c[2]:.9g}"/></transform>'
                       f'<ref id="black"/></shape>')
    out.append("</scene>")
    return "\n".join(out) + "\n"


def _frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """_rotation_to's tangent and bitangent for every row of normals (N, 3) at once."""
    a = np.where((np.abs(normals[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    t = np.cross(a, normals)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return t, np.cross(normals, t)


RADIANCE_LEVELS = 16   # the meshes of a --lights-as-mesh scene (a factor 1.8 apart at 4 decades)


def mesh_file_name(stem: str, level: int | None) -> str:
    """The PLY file of one level of lights (None: of the lights' enclosures) beside the
    scene `stem`.xml."""
    return f"{stem}.enclosures.ply" if level is None else f"{stem}.lights-{level}.ply"


def light_triangles(spec: ManyLightsSpec, drawn: DrawnLights) -> np.ndarray:
    """(N, 3, 3) the mesh form's lights: each the half (p, p + e1, p + e2) of the square
    light p + a e1 + b e2 of the XML form, so the same corner, edges and normal."""
    half = spec.side / 2
    t, b = _frames(drawn.normals)
    c = drawn.centres
    return np.stack([c - half * (t + b), c + half * (t - b), c + half * (b - t)], axis=1)


def radiance_levels(spec: ManyLightsSpec, drawn: DrawnLights,
                    levels: int) -> tuple[np.ndarray, np.ndarray]:
    """(N,) each light's level, the powers' decades cut into `levels` equal steps, and
    (levels, 3) each level's radiance for the mesh form's half-size lights: twice the mean
    of its lights' (so the total power is that of the XML form); zero where a level is
    empty."""
    if not 1 <= levels <= 1000:
        raise ManylightsError(f"radiance levels must be in 1..1000 (got {levels})")
    if spec.decades > 0:
        level = np.minimum((drawn.decade / spec.decades * levels).astype(np.int64), levels - 1)
    else:
        level = np.zeros(len(drawn.decade), np.int64)
    count = np.bincount(level, minlength=levels)
    total = np.stack([np.bincount(level, drawn.radiance[:, i], minlength=levels)
                      for i in range(3)], axis=1)
    mean = np.divide(total, count[:, None], out=np.zeros_like(total), where=count[:, None] > 0)
    return level, 2.0 * mean


def many_lights_mesh(spec: ManyLightsSpec, stem: str,
                     levels: int = RADIANCE_LEVELS) -> tuple[str, dict[str, bytes]]:
    """The scene with its lights as triangles of binary PLY meshes, one mesh per level of
    radiance (radiance_levels), and the enclosing boxes one more: (the XML, {file name: PLY
    bytes}), the names relative to the XML's folder. 10^6 lights are `levels` <shape>
    elements and 49 MB of meshes.

    The lights (light_triangles) are halves of the XML form's squares with twice the
    radiance: the same power, where the XML form's radiance varies per light and the
    mesh's per level. (A radiance per face is in the PLY format, and Mitsuba 3 reads
    per-face `r g b` as the `face_color` mesh attribute, but Mitsuba 3.9.1 crashes
    sampling an area emitter whose radiance is a `mesh_attribute` texture, so a mesh here
    has one radiance.)"""
    from manylights.scene.ply_writer import boxes_ply, triangles_ply
    drawn = draw_lights(spec)
    tris = light_triangles(spec, drawn)
    level, radiance = radiance_levels(spec, drawn, levels)
    out = scene_head(spec, int(drawn.occluded.sum()))
    out.append(f'  <!-- {spec.lights} lights: the triangles of {mesh_file_name(stem, 0)} to '
               f'{mesh_file_name(stem, levels - 1)}, one radiance each -->')
    files = {}
    for k in range(levels):
        mine = level == k
        if not mine.any():
            continue
        name = mesh_file_name(stem, k)
        files[name] = triangles_ply(tris[mine])
        r = radiance[k]
        out.append(f'  <shape type="ply"><string name="filename" value="{name}"/>'
                   f'<ref id="black"/><emitter type="area"><rgb name="radiance" '
                   f'value="{r[0]:.9g} {r[1]:.9g} {r[2]:.9g}"/></emitter></shape>')
    if drawn.occluded.any():
        box = 1.5 * spec.side / 2
        inside = drawn.centres[drawn.occluded]
        name = mesh_file_name(stem, None)
        files[name] = boxes_ply(inside - box, inside + box)
        out.append(f'  <shape type="ply"><string name="filename" value="{name}"/>'
                   f'<ref id="black"/></shape>')
    out.append("</scene>")
    return "\n".join(out) + "\n", files


def add_command(subparsers) -> None:
    from manylights.scene.rooms import RoomsSpec
    rooms = RoomsSpec()
    g = subparsers.add_parser("generate", help="write a procedural many-light scene (Mitsuba XML)")
    g.add_argument("-n", "--lights", type=int, default=None,
                   help="number of lights (1..10^6; default 1000; not with --layout rooms)")
    g.add_argument("--decades", type=float, default=None,
                   help="spread of light powers (default 4; not with --layout rooms)")
    g.add_argument("--light-size", type=float, default=None,
                   help="side of each square light (default 0.05; rooms: min(0.15, 0.4 "
                        "room / grid))")
    g.add_argument("--total-light-area", type=float, default=None,
                   help="the lights' total area, the side then sqrt(area / N) instead of "
                        "--light-size (the same area at every N)")
    g.add_argument("--layout", choices=LAYOUTS + ("rooms",), default="volume",
                   help="volume: lights scattered above the floor, the camera above them; "
                        "ceiling: a thin layer under a ceiling, the camera below it; "
                        "rooms: a floor of rooms joined by doorways, lights under every "
                        "room's ceiling, the camera looking through a doorway")
    g.add_argument("--occluded", type=float, default=None,
                   help="share of lights enclosed in a box (0..1; not with --layout rooms)")
    g.add_argument("--rooms", type=int, default=None,
                   help=f"rooms layout: R x R rooms (default {rooms.rooms})")
    g.add_argument("--room-grid", type=int, default=None,
                   help=f"rooms layout: g x g lights in every room (default {rooms.grid})")
    g.add_argument("--door-width", type=float, default=None,
                   help=f"rooms layout: doorway width (default {rooms.door_width:g}; the room "
                        f"is {rooms.room_size:g} wide)")
    g.add_argument("--door-height", type=float, default=None,
                   help=f"rooms layout: doorway height (default {rooms.door_height:g}; the "
                        f"room is {rooms.room_height:g} high)")
    g.add_argument("--lights-as-mesh", action="store_true",
                   help="write the lights as triangles of binary PLY meshes beside the scene "
                        "(OUTPUT's stem + .lights-K.ply), one mesh per level of radiance, "
                        "each light half of the square light with twice its radiance; for "
                        "10^5 to 10^6 lights, which as XML elements load slowly (not with "
                        "--layout rooms)")
    g.add_argument("--radiance-levels", type=int, default=None,
                   help=f"with --lights-as-mesh: the number of meshes, the powers' decades "
                        f"cut into this many steps (default {RADIANCE_LEVELS})")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--width", type=int, default=None, help="default 128; rooms 256")
    g.add_argument("--height", type=int, default=None, help="default 96; rooms 192")
    g.add_argument("--spp", type=int, default=16)
    g.add_argument("-o", "--output", required=True, help="scene file to write")
    g.set_defaults(func=cmd_generate)


_ROOMS_ONLY = ("rooms", "room_grid", "door_width", "door_height")
_SCATTER_ONLY = ("lights", "decades", "total_light_area", "occluded", "lights_as_mesh",
                 "radiance_levels")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def generated_scene(args, stem: str = "scene") -> tuple[str, dict[str, bytes]]:
    """The scene the generate command's arguments describe, as its XML and the mesh files
    it names ({file name relative to the XML: bytes}; none unless --lights-as-mesh), `stem`
    the XML file's name without its suffix; a flag that does not apply to the chosen layout
    is refused rather than ignored."""
    rooms = args.layout == "rooms"
    for name in _SCATTER_ONLY if rooms else _ROOMS_ONLY:
        if getattr(args, name, None) not in (None, False):
            raise ManylightsError(f"{_flag(name)} does not apply to --layout {args.layout}")
    if rooms:
        from manylights.scene.rooms import RoomsSpec, rooms_xml
        given = {k: getattr(args, a) for k, a in (
            ("rooms", "rooms"), ("grid", "room_grid"), ("door_width", "door_width"),
            ("door_height", "door_height"), ("light_size", "light_size"), ("width", "width"),
            ("height", "height")) if getattr(args, a) is not None}
        return rooms_xml(RoomsSpec(seed=args.seed, spp=args.spp, **given)), {}
    given = {k: getattr(args, k) for k in ("lights", "decades", "light_size", "occluded",
                                           "width", "height")
             if getattr(args, k) is not None}
    spec = ManyLightsSpec(seed=args.seed, spp=args.spp, total_light_area=args.total_light_area,
                          layout=args.layout, **given)
    levels = getattr(args, "radiance_levels", None)
    if getattr(args, "lights_as_mesh", False):
        return many_lights_mesh(spec, stem, RADIANCE_LEVELS if levels is None else levels)
    if levels is not None:
        raise ManylightsError("--radiance-levels applies to --lights-as-mesh only")
    return many_lights_xml(spec), {}


def generated_xml(args) -> str:
    """The XML of generated_scene (without its mesh files)."""
    return generated_scene(args)[0]


def cmd_generate(args) -> int:
    from pathlib import Path

    from manylights.renderer.output import atomic_path
    out = Path(args.output)
    text, files = generated_scene(args, out.stem)
    # The meshes first: the XML never names a file that is not there yet.
    for name, data in files.items():
        with atomic_path(out.parent / name) as tmp:
            with open(tmp, "wb") as f:
                f.write(data)
    with atomic_path(out) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
    return 0
