"""scenes/wall-lights-1k.xml: the Cornell room of scenes/cornell-36.xml with its ceiling
lights replaced by 1,024 small square lights (4 cm) mounted 1 mm in front of its left, right
and back walls and its ceiling, 16 x 16 on each, facing into the room, radiance log-uniform
over two decades. From a point on a wall, that wall's lights are a millimetre in front of it
and face away: a light sampler's bounds must know the point is behind them.

    python benchmarks/wall_lights_scene.py [-o scenes/wall-lights-1k.xml]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SIDE, GRID, OFFSET = 0.04, 16, 0.001

# Per surface: the rectangle's local x and y axes (times the half side) and its normal, and
# the centre of the light at grid coordinates (a, b) in [-0.9, 0.9].
SURFACES = {
    "left": ((0, 1, 0), (0, 0, 1), (1, 0, 0), lambda a, b: (-1 + OFFSET, 1 + a, b)),
    "right": ((0, 0, 1), (0, 1, 0), (-1, 0, 0), lambda a, b: (1 - OFFSET, 1 + b, a)),
    "back": ((1, 0, 0), (0, 1, 0), (0, 0, 1), lambda a, b: (a, 1 + b, -1 + OFFSET)),
    "ceiling": ((1, 0, 0), (0, 0, 1), (0, -1, 0), lambda a, b: (a, 2 - OFFSET, b)),
}


def wall_lights_xml(seed: int = 5) -> str:
    base = (ROOT / "scenes" / "cornell-36.xml").read_text().splitlines()
    head = [ln for ln in base if "<emitter" not in ln and "</scene>" not in ln]
    rng = np.random.default_rng(seed)
    u = np.linspace(-0.9, 0.9, GRID)
    h = SIDE / 2
    out = head
    for x, y, z, centre in SURFACES.values():
        for a in u:
            for b in u:
                t = centre(a, b)
                m = [[h * x[i], h * y[i], z[i], t[i]] for i in range(3)] + [[0, 0, 0, 1]]
                radiance = 10 ** rng.uniform(0, 2) * rng.uniform(0.7, 1.0, 3)
                out.append('  <shape type="rectangle"><transform name="to_world"><matrix value="'
                           + " ".join(f"{v:.9g}" for row in m for v in row)
                           + '"/></transform><ref id="__black"/><emitter type="area">'
                           '<rgb name="radiance" value="'
                           + " ".join(f"{v:.6g}" for v in radiance) + '"/></emitter></shape>')
    out.append("</scene>")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "scenes" / "wall-lights-1k.xml"))
    args = ap.parse_args(argv)
    Path(args.output).write_text(wall_lights_xml())
    return 0


if __name__ == "__main__":
    sys.exit(main())
