"""A procedural building floor, written as Mitsuba 3 XML: a scene where visibility decides.

R x R rooms on a square grid, each `room_size` square and `room_height` high, separated by
walls `wall` thick (boxes, so every wall has two faces and a thickness). Every wall between
two rooms has a doorway at its middle, `door_width` wide and `door_height` high, framed by
jambs (posts and a head a little deeper than the wall, so grazing rays meet an edge); the
outer walls are closed. Each room has a box or two on its floor, kept off the lines between
its doorways, and g x g small square area lights just under its ceiling, facing down. The
brightness varies by room (log-uniform over `room_decades`) and by light (over
`light_decades`), with a tint per light; the radiance is normalised so that the mean room
receives a floor irradiance of about 1.

The camera stands in a room of the first column, on the line of doorways that runs along +x
through the middle of that row, and looks through the doorway into the next rooms: most of
the lights near any point it sees are behind a wall, and only the rooms in line with it are
seen at all. Nothing else lights the floor; the outside of the building is never seen.

The lights are written compactly (a scale, a rotation and a translation per rectangle rather
than a 4 x 4 matrix), which both this project's parser and Mitsuba 3 read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from manylights.errors import ManylightsError

CEILING_GAP = 0.005   # between the ceiling and the lights under it
FRAME = 0.08          # width of a door jamb (post) and of the head over the doorway
FRAME_DEPTH = 0.02    # how far a jamb stands out of the wall on each side
BOX_CLEARANCE = 0.05  # between a box and a doorway's line, and between a box and a wall
MAX_LIGHTS = 1_000_000


@dataclass(frozen=True)
class RoomsSpec:
    rooms: int = 4                 # R: R x R rooms
    grid: int = 8                  # g: g x g lights per room
    door_width: float = 1.0
    door_height: float = 2.2
    seed: int = 0
    width: int = 256
    height: int = 192
    spp: int = 16
    room_size: float = 4.0         # inside of a room, wall to wall
    room_height: float = 3.0
    wall: float = 0.2              # wall thickness
    light_size: float | None = None   # side of each light; None: min(0.15, 0.4 room / g)
    room_decades: float = 2.0      # spread of the rooms' brightness
    light_decades: float = 1.0     # spread of the lights' brightness within a room

    @property
    def lights(self) -> int:
        return self.rooms ** 2 * self.grid ** 2

    @property
    def side(self) -> float:
        if self.light_size is not None:
            return self.light_size
        return min(0.15, 0.4 * self.room_size / self.grid)

    @property
    def pitch(self) -> float:
        """From one room's wall line to the next."""
        return self.room_size + self.wall

    @property
    def extent(self) -> float:
        """The building's side, outer wall to outer wall."""
        return self.rooms * self.pitch + self.wall

    def validate(self) -> "RoomsSpec":
        if not 2 <= self.rooms <= 100:
            raise ManylightsError(f"rooms must be in 2..100 (got {self.rooms})")
        if not 1 <= self.grid <= 1000:
            raise ManylightsError(f"lights per room side must be in 1..1000 (got {self.grid})")
        if self.lights > MAX_LIGHTS:
            raise ManylightsError(f"{self.rooms}^2 rooms x {self.grid}^2 lights = {self.lights} "
                                  f"lights, more than {MAX_LIGHTS}")
        for name in ("room_size", "room_height", "wall", "door_width", "door_height"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ManylightsError(f"{name.replace('_', ' ')} must be positive (got {v})")
        # Half a room beside the doorway leaves room for the jambs and a box in each corner.
        if self.door_width > self.room_size / 2:
            raise ManylightsError(f"door width must be at most half the room "
                                  f"({self.room_size / 2:g}; got {self.door_width:g})")
        if self.door_height > self.room_height - 2 * FRAME:
            raise ManylightsError(f"door height must be at most "
                                  f"{self.room_height - 2 * FRAME:g} (got {self.door_height:g})")
        if not (math.isfinite(self.side) and 0 < self.side < self.room_size / self.grid):
            raise ManylightsError(f"light size must be in (0, {self.room_size / self.grid:g}), "
                                  f"the lights' spacing (got {self.side:g})")
        for name in ("room_decades", "light_decades"):
            v = getattr(self, name)
            if not 0 <= v <= 30:
                raise ManylightsError(f"{name.replace('_', ' ')} must be in 0..30 (got {v})")
        if self.width < 1 or self.height < 1 or self.spp < 1:
            raise ManylightsError(f"width, height and spp must be at least 1 "
                                  f"(got {self.width}, {self.height}, {self.spp})")
        return self

    def room_origin(self, i, j):
        """The inside corner (smallest x and z) of room (i, j), i along x, j along z; the
        building is centred on the origin (smaller coordinates: a smaller ray epsilon)."""
        o = self.wall - self.extent / 2
        return o + np.asarray(i) * self.pitch, o + np.asarray(j) * self.pitch

    @property
    def camera_row(self) -> int:
        return (self.rooms - 1) // 2


def _f(v: float) -> str:
    return f"{v:.6g}"


def _box(lo, hi, material: str) -> str:
    """An axis-aligned box from corner lo to corner hi (a `cube` is [-1, 1]^3)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    h, c = (hi - lo) / 2, (hi + lo) / 2
    return (f'  <shape type="cube"><transform name="to_world"><scale x="{_f(h[0])}" '
            f'y="{_f(h[1])}" z="{_f(h[2])}"/><translate x="{_f(c[0])}" y="{_f(c[1])}" '
            f'z="{_f(c[2])}"/></transform><ref id="{material}"/></shape>')


def wall_boxes(spec: RoomsSpec) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """(lo, hi, material) of every box of the walls: pillars where walls meet, closed outer
    segments, and for each inner segment the two wall pieces, the two jambs and the head
    ("jamb") and the lintel."""
    t, hgt, p = spec.wall, spec.room_height, spec.pitch
    w0 = -spec.extent / 2   # the first wall line
    half_door = spec.door_width / 2
    out = []
    r = spec.rooms
    for i in range(r + 1):
        for j in range(r + 1):
            x, z = w0 + i * p, w0 + j * p
            out.append(((x, 0, z), (x + t, hgt, z + t), "wall"))
    # A segment as (along, across): `along` runs along the wall from a0 to a1, `across` is
    # the wall line's low side c; mapped to (x, z) by `axis` (0: the wall runs along x).
    def piece(axis, a0, a1, c0, c1, y0, y1, material="wall"):
        if axis == 0:
            out.append(((a0, y0, c0), (a1, y1, c1), material))
        else:
            out.append(((c0, y0, a0), (c1, y1, a1), material))

    for axis in (0, 1):
        for line in range(r + 1):
            c = w0 + line * p
            for k in range(r):
                a0, a1 = w0 + k * p + t, w0 + (k + 1) * p
                if line in (0, r):   # outer wall: closed
                    piece(axis, a0, a1, c, c + t, 0, hgt)
                    continue
                mid = (a0 + a1) / 2
                d0, d1 = mid - half_door, mid + half_door
                cf0, cf1 = c - FRAME_DEPTH, c + t + FRAME_DEPTH
                dh = spec.door_height
                piece(axis, a0, d0 - FRAME, c, c + t, 0, hgt)          # wall beside
                piece(axis, d1 + FRAME, a1, c, c + t, 0, hgt)
                piece(axis, d0 - FRAME, d0, cf0, cf1, 0, dh, "jamb")   # jambs
                piece(axis, d1, d1 + FRAME, cf0, cf1, 0, dh, "jamb")
                piece(axis, d0 - FRAME, d1 + FRAME, cf0, cf1, dh, dh + FRAME, "jamb")   # head
                piece(axis, d0 - FRAME, d1 + FRAME, c, c + t, dh + FRAME, hgt)  # lintel
    return [(np.array(lo, np.float64), np.array(hi, np.float64), m) for lo, hi, m in out]


def furniture_boxes(spec: RoomsSpec, rng: np.random.Generator):
    """One or two boxes per room, each in its own quadrant, clear of the lines joining the
    room's doorways and of the walls (and of the jambs standing out of them)."""
    r, s = spec.rooms, spec.room_size
    n = r * r
    count = rng.integers(1, 3, n)
    quadrants = np.argsort(rng.random((n, 4)), axis=1)[:, :2]   # two distinct quadrants
    half = rng.uniform(0.15, 0.45, (n, 2, 2))                   # half sizes in x and z
    tall = rng.uniform(0.3, 1.0, (n, 2))
    pos = rng.random((n, 2, 2))
    near = spec.door_width / 2 + BOX_CLEARANCE              # from the room's centre lines
    far = s / 2 - BOX_CLEARANCE - FRAME_DEPTH               # to the walls
    half = np.minimum(half, (far - near) / 2)
    out = []
    for room in range(n):
        i, j = divmod(room, r)
        ox, oz = spec.room_origin(i, j)
        cx, cz = ox + s / 2, oz + s / 2
        for b in range(count[room]):
            q = quadrants[room, b]
            sign = np.array([1.0 if q & 1 else -1.0, 1.0 if q & 2 else -1.0])
            hx, hz = half[room, b]
            lo_off = near + np.array([hx, hz])
            hi_off = far - np.array([hx, hz])
            off = lo_off + pos[room, b] * (hi_off - lo_off)
            centre = np.array([cx, cz]) + sign * off
            out.append((np.array([centre[0] - hx, 0.0, centre[1] - hz]),
                        np.array([centre[0] + hx, tall[room, b], centre[1] + hz])))
    return out


def light_grid(spec: RoomsSpec, rng: np.random.Generator):
    """Centres (N, 3) of the lights and their radiance (N, 3), room by room, g x g each."""
    r, g, s = spec.rooms, spec.grid, spec.room_size
    room_scale = 10.0 ** rng.uniform(-spec.room_decades / 2, spec.room_decades / 2, r * r)
    light_scale = 10.0 ** rng.uniform(-spec.light_decades / 2, spec.light_decades / 2,
                                      spec.lights)
    tint = rng.uniform(0.6, 1.0, (spec.lights, 3))
    ii, jj, a, b = (x.ravel() for x in np.meshgrid(np.arange(r), np.arange(r), np.arange(g),
                                                   np.arange(g), indexing="ij"))
    ox, oz = spec.room_origin(ii, jj)
    y = spec.room_height - CEILING_GAP
    centres = np.column_stack([ox + (a + 0.5) / g * s, np.full(ii.size, y),
                               oz + (b + 0.5) / g * s])
    # A room's power, sum of pi A L over its lights, is the floor's area times the scales:
    # a floor irradiance of about the room's scale.
    base = s * s / (math.pi * g * g * spec.side ** 2)
    radiance = (base * room_scale[ii * r + jj] * light_scale)[:, None] * tint
    return centres, radiance


def camera(spec: RoomsSpec) -> tuple[np.ndarray, np.ndarray]:
    """Origin and target: in room (0, camera_row), on its row's line of doorways, 35 % of the
    way across the room, looking along +x and a little down through the doorway."""
    ox, oz = spec.room_origin(0, spec.camera_row)
    z = oz + spec.room_size / 2
    eye = np.array([ox + 0.35 * spec.room_size, 1.5, z])
    target = np.array([spec.extent / 2, 1.0, z])
    return eye, target


def rooms_xml(spec: RoomsSpec) -> str:
    spec.validate()
    rng = np.random.default_rng(spec.seed)
    centres, radiance = light_grid(spec, rng)
    furniture = furniture_boxes(spec, rng)
    eye, target = camera(spec)
    half_extent = spec.extent / 2
    hgt = spec.room_height
    out = ['<scene version="3.0.0">',
           f'  <!-- manylights generate, rooms layout: {spec.rooms} x {spec.rooms} rooms, '
           f'{spec.grid} x {spec.grid} lights each ({spec.lights} lights, size {spec.side:g}), '
           f'doorways {spec.door_width:g} x {spec.door_height:g} (seed {spec.seed}) -->',
           '  <default name="hide_emitters" value="false"/>',
           '  <integrator type="direct"><boolean name="hide_emitters" value="$hide_emitters"/></integrator>',
           '  <sensor type="perspective">',
           '    <float name="fov" value="70"/>',
           '    <string name="fov_axis" value="x"/>',
           f'    <transform name="to_world"><lookat origin="{" ".join(map(_f, eye))}" '
           f'target="{" ".join(map(_f, target))}" up="0 1 0"/></transform>',
           f'    <sampler type="independent"><integer name="sample_count" value="{spec.spp}"/></sampler>',
           f'    <film type="hdrfilm"><integer name="width" value="{spec.width}"/>'
           f'<integer name="height" value="{spec.height}"/><rfilter type="box"/></film>',
           '  </sensor>',
           '  <bsdf type="diffuse" id="floor"><rgb name="reflectance" value="0.55 0.5 0.45"/></bsdf>',
           '  <bsdf type="diffuse" id="ceiling"><rgb name="reflectance" value="0.8 0.8 0.8"/></bsdf>',
           '  <bsdf type="diffuse" id="wall"><rgb name="reflectance" value="0.7 0.7 0.68"/></bsdf>',
           '  <bsdf type="diffuse" id="jamb"><rgb name="reflectance" value="0.45 0.32 0.2"/></bsdf>',
           '  <bsdf type="diffuse" id="box"><rgb name="reflectance" value="0.6 0.45 0.3"/></bsdf>',
           '  <bsdf type="diffuse" id="black"><rgb name="reflectance" value="0 0 0"/></bsdf>',
           f'  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/>'
           f'<scale value="{_f(half_extent)}"/></transform><ref id="floor"/></shape>',
           f'  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/>'
           f'<scale value="{_f(half_extent)}"/><translate y="{_f(hgt)}"/></transform>'
           f'<ref id="ceiling"/></shape>']
    for lo, hi, material in wall_boxes(spec):
        out.append(_box(lo, hi, material))
    for lo, hi in furniture:
        out.append(_box(lo, hi, "box"))
    half = spec.side / 2
    # +z turned to -y: the rectangle faces down.
    light_head = (f'  <shape type="rectangle"><transform name="to_world"><scale value="{_f(half)}"/>'
                  f'<rotate x="1" angle="90"/>')
    for c, rad in zip(centres, radiance):
        out.append(f'{light_head}<translate x="{_f(c[0])}" y="{_f(c[1])}" z="{_f(c[2])}"/>'
                   f'</transform><ref id="black"/><emitter type="area"><rgb name="radiance" '
                   f'value="{_f(rad[0])} {_f(rad[1])} {_f(rad[2])}"/></emitter></shape>')
    out.append("</scene>")
    return "\n".join(out) + "\n"
