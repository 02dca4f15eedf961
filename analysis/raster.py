"""Drawing into numpy RGB images without a plotting library: a built-in 5x7 bitmap font
(with descenders), anti-aliased lines, markers, rectangles.

Images are float arrays (H, W, 3) in [0, 1] while drawing (sRGB-encoded display values,
not radiance), turned into uint8 with `to_uint8` at the end.
"""

from __future__ import annotations

import numpy as np

# One glyph per line: the character, then its rows top to bottom, 5 columns each ('#' ink).
# Rows 0-6 hold capitals and ascenders (baseline under row 6); rows 7-8 are descenders.
_GLYPHS = r"""
0 .###. #...# #..## #.#.# ##..# #...# .###.
1 ..#.. .##.. ..#.. ..#.. ..#.. ..#.. .###.
2 .###. #...# ....# ...#. ..#.. .#... #####
3 ##### ...#. ..#.. ...#. ....# #...# .###.
4 ...#. ..##. .#.#. #..#. ##### ...#. ...#.
5 ##### #.... ####. ....# ....# #...# .###.
6 ..##. .#... #.... ####. #...# #...# .###.
7 ##### ....# ...#. ..#.. .#... .#... .#...
8 .###. #...# #...# .###. #...# #...# .###.
9 .###. #...# #...# .#### ....# ...#. .##..
A .###. #...# #...# ##### #...# #...# #...#
B ####. #...# #...# ####. #...# #...# ####.
C .###. #...# #.... #.... #.... #...# .###.
D ###.. #..#. #...# #...# #...# #..#. ###..
E ##### #.... #.... ####. #.... #.... #####
F ##### #.... #.... ####. #.... #.... #....
G .###. #...# #.... #.### #...# #...# .####
H #...# #...# #...# ##### #...# #...# #...#
I .###. ..#.. ..#.. ..#.. ..#.. ..#.. .###.
J ..### ...#. ...#. ...#. ...#. #..#. .##..
K #...# #..#. #.#.. ##... #.#.. #..#. #...#
L #.... #.... #.... #.... #.... #.... #####
M #...# ##.## #.#.# #.#.# #...# #...# #...#
N #...# #...# ##..# #.#.# #..## #...# #...#
O .###. #...# #...# #...# #...# #...# .###.
P ####. #...# #...# ####. #.... #.... #....
Q .###. #...# #...# #...# #.#.# #..#. .##.#
R ####. #...# #...# ####. #.#.. #..#. #...#
S .#### #.... #.... .###. ....# ....# ####.
T ##### ..#.. ..#.. ..#.. ..#.. ..#.. ..#..
U #...# #...# #...# #...# #...# #...# .###.
V #...# #...# #...# #...# #...# .#.#. ..#..
W #...# #...# #...# #.#.# #.#.# #.#.# .#.#.
X #...# #...# .#.#. ..#.. .#.#. #...# #...#
Y #...# #...# .#.#. ..#.. ..#.. ..#.. ..#..
Z ##### ....# ...#. ..#.. .#... #.... #####
a ..... ..... .###. ....# .#### #...# .####
b #.... #.... #.##. ##..# #...# #...# ####.
c ..... ..... .###. #.... #.... #...# .###.
d ....# ....# .##.# #..## #...# #...# .####
e ..... ..... .###. #...# ##### #.... .###.
f ..##. .#..# .#... ###.. .#... .#... .#...
g ..... ..... .#### #...# #...# #...# .#### ....# .###.
h #.... #.... #.##. ##..# #...# #...# #...#
i ..#.. ..... .##.. ..#.. ..#.. ..#.. .###.
j ...#. ..... ..##. ...#. ...#. ...#. ...#. #..#. .##..
k #.... #.... #..#. #.#.. ##... #.#.. #..#.
l .##.. ..#.. ..#.. ..#.. ..#.. ..#.. .###.
m ..... ..... ##.#. #.#.# #.#.# #.#.# #.#.#
n ..... ..... #.##. ##..# #...# #...# #...#
o ..... ..... .###. #...# #...# #...# .###.
p ..... ..... ####. #...# #...# #...# ####. #.... #....
q ..... ..... .#### #...# #...# #...# .#### ....# ....#
r ..... ..... #.##. ##..# #.... #.... #....
s ..... ..... .###. #.... .###. ....# ####.
t .#... .#... ###.. .#... .#... .#..# ..##.
u ..... ..... #...# #...# #...# #..## .##.#
v ..... ..... #...# #...# #...# .#.#. ..#..
w ..... ..... #...# #...# #.#.# #.#.# .#.#.
x ..... ..... #...# .#.#. ..#.. .#.#. #...#
y ..... ..... #...# #...# #...# #...# .#### ....# .###.
z ..... ..... ##### ...#. ..#.. .#... #####
. ..... ..... ..... ..... ..... .##.. .##..
, ..... ..... ..... ..... ..... .##.. .##.. ..#.. .#...
- ..... ..... ..... ##### ..... ..... .....
+ ..... ..#.. ..#.. ##### ..#.. ..#.. .....
= ..... ..... ##### ..... ##### ..... .....
: ..... .##.. .##.. ..... .##.. .##.. .....
; ..... .##.. .##.. ..... .##.. .##.. ..#.. .#...
/ ....# ....# ...#. ..#.. .#... #.... #....
( ...#. ..#.. .#... .#... .#... ..#.. ...#.
) .#... ..#.. ...#. ...#. ...#. ..#.. .#...
[ .###. .#... .#... .#... .#... .#... .###.
] .###. ...#. ...#. ...#. ...#. ...#. .###.
% ##... ##..# ...#. ..#.. .#... #..## ...##
_ ..... ..... ..... ..... ..... ..... ..... #####
< ...#. ..#.. .#... #.... .#... ..#.. ...#.
> .#... ..#.. ...#. ....# ...#. ..#.. .#...
' ..#.. ..#.. .#... ..... ..... ..... .....
" .#.#. .#.#. ..... ..... ..... ..... .....
* ..... ..#.. #.#.# .###. #.#.# ..#.. .....
? .###. #...# ....# ...#. ..#.. ..... ..#..
! ..#.. ..#.. ..#.. ..#.. ..#.. ..... ..#..
| ..#.. ..#.. ..#.. ..#.. ..#.. ..#.. ..#..
~ ..... ..... .#... #.#.# ...#. ..... .....
# .#.#. .#.#. ##### .#.#. ##### .#.#. .#.#.
^ ..#.. .#.#. #...# ..... ..... ..... .....
"""

GLYPH_W, GLYPH_H = 5, 9        # cell without spacing; rows 7-8 are descenders
ADVANCE_X, ADVANCE_Y = 6, 11   # pixels per character and per line, at scale 1


def _parse_glyphs() -> dict[str, np.ndarray]:
    out = {" ": np.zeros((GLYPH_H, GLYPH_W), bool)}
    for line in _GLYPHS.strip("\n").splitlines():
        ch, *rows = line.split()
        g = np.zeros((GLYPH_H, GLYPH_W), bool)
        for i, row in enumerate(rows[:GLYPH_H]):
            assert len(row) == GLYPH_W, (ch, row)
            g[i] = [c == "#" for c in row]
        out[ch] = g
    return out


GLYPHS = _parse_glyphs()


def text_size(text: str, scale: int = 1) -> tuple[int, int]:
    """(width, height) in pixels of `text` (one or more lines) at `scale`."""
    lines = text.split("\n")
    w = max((len(s) for s in lines), default=0) * ADVANCE_X - 1
    h = (len(lines) - 1) * ADVANCE_Y + GLYPH_H
    return max(w, 0) * scale, h * scale


def text_mask(text: str, scale: int = 1) -> np.ndarray:
    """A boolean (h, w) mask of `text`; characters outside the font are drawn as '?'."""
    w, h = text_size(text, 1)
    mask = np.zeros((h, max(w, 1)), bool)
    for li, line in enumerate(text.split("\n")):
        for ci, ch in enumerate(line):
            g = GLYPHS.get(ch, GLYPHS["?"])
            y, x = li * ADVANCE_Y, ci * ADVANCE_X
            mask[y:y + GLYPH_H, x:x + GLYPH_W] |= g
    if scale > 1:
        mask = np.kron(mask, np.ones((scale, scale), bool))
    return mask


def _blend(img, y0, x0, alpha, colour):
    """Blend `colour` into img with coverage `alpha` (2-D) at (y0, x0), clipped to img."""
    h, w = alpha.shape
    H, W = img.shape[:2]
    ya, xa = max(0, -y0), max(0, -x0)
    yb, xb = min(h, H - y0), min(w, W - x0)
    if ya >= yb or xa >= xb:
        return
    a = alpha[ya:yb, xa:xb, None]
    region = img[y0 + ya:y0 + yb, x0 + xa:x0 + xb]
    region[...] = region * (1.0 - a) + np.asarray(colour, np.float64) * a


def draw_text(img, x: int, y: int, text: str, colour=(0, 0, 0), scale: int = 1,
              anchor: str = "lt", rotate: bool = False) -> tuple[int, int]:
    """Draw `text` with its anchor at (x, y): anchor is two letters, horizontal (l, c, r)
    then vertical (t, m, b), of the text's box. `rotate` turns it 90 degrees
    anticlockwise (for a y-axis label). Returns the box's (width, height)."""
    m = text_mask(text, scale)
    if rotate:
        m = np.rot90(m)
    h, w = m.shape
    ax, ay = anchor[0], anchor[1]
    x0 = x - (w // 2 if ax == "c" else w if ax == "r" else 0)
    y0 = y - (h // 2 if ay == "m" else h if ay == "b" else 0)
    _blend(img, int(y0), int(x0), m.astype(np.float64), colour)
    return w, h


def fill_rect(img, x0: int, y0: int, x1: int, y1: int, colour) -> None:
    """Fill the pixels x0 <= x < x1, y0 <= y < y1 (clipped)."""
    H, W = img.shape[:2]
    x0, x1 = max(0, int(x0)), min(W, int(x1))
    y0, y1 = max(0, int(y0)), min(H, int(y1))
    if x0 < x1 and y0 < y1:
        img[y0:y1, x0:x1] = colour


def draw_line(img, x0: float, y0: float, x1: float, y1: float, colour, width: float = 1.0,
              dash: float | None = None) -> None:
    """An anti-aliased segment (pixel centres at integer + 0.5), optionally dashed with
    dashes and gaps of `dash` pixels."""
    if dash:
        length = float(np.hypot(x1 - x0, y1 - y0))
        n = max(1, int(length // dash))
        for i in range(0, n, 2):
            t0, t1 = i * dash / length, min((i + 1) * dash / length, 1.0)
            draw_line(img, x0 + (x1 - x0) * t0, y0 + (y1 - y0) * t0,
                      x0 + (x1 - x0) * t1, y0 + (y1 - y0) * t1, colour, width)
        return
    r = width / 2.0
    H, W = img.shape[:2]
    xa, xb = int(np.floor(min(x0, x1) - r - 1)), int(np.ceil(max(x0, x1) + r + 1))
    ya, yb = int(np.floor(min(y0, y1) - r - 1)), int(np.ceil(max(y0, y1) + r + 1))
    xa, ya = max(xa, 0), max(ya, 0)
    xb, yb = min(xb, W), min(yb, H)
    if xa >= xb or ya >= yb:
        return
    py, px = np.mgrid[ya:yb, xa:xb] + 0.5
    dx, dy = x1 - x0, y1 - y0
    L2 = dx * dx + dy * dy
    t = np.zeros_like(px) if L2 == 0 else np.clip(((px - x0) * dx + (py - y0) * dy) / L2, 0, 1)
    d = np.hypot(px - (x0 + t * dx), py - (y0 + t * dy))
    alpha = np.clip(r + 0.5 - d, 0.0, 1.0)
    _blend(img, ya, xa, alpha, colour)


def draw_polyline(img, xs, ys, colour, width: float = 1.0) -> None:
    for i in range(len(xs) - 1):
        draw_line(img, xs[i], ys[i], xs[i + 1], ys[i + 1], colour, width)


MARKERS = ("o", "s", "^", "D", "v", "x")


def draw_marker(img, x: float, y: float, kind: str, colour, size: float = 4.0) -> None:
    """A filled marker centred at (x, y): o circle, s square, ^/v triangles, D diamond,
    x cross; coverage from 4x4 supersampling."""
    if kind == "x":
        draw_line(img, x - size, y - size, x + size, y + size, colour, 2.0)
        draw_line(img, x - size, y + size, x + size, y - size, colour, 2.0)
        return
    r = int(np.ceil(size)) + 1
    xa, ya = int(np.floor(x)) - r, int(np.floor(y)) - r
    n = 2 * r + 1
    sub = (np.arange(n * 4) + 0.5) / 4.0
    py, px = np.meshgrid(ya + sub, xa + sub, indexing="ij")
    u, v = px - x, py - y
    if kind == "s":
        inside = (np.abs(u) <= size * 0.85) & (np.abs(v) <= size * 0.85)
    elif kind == "D":
        inside = np.abs(u) + np.abs(v) <= size * 1.15
    elif kind in ("^", "v"):
        v = v if kind == "^" else -v
        inside = (v <= size * 0.8) & (v >= 2.0 * np.abs(u) - size * 1.2)
    else:
        inside = u * u + v * v <= size * size
    alpha = inside.reshape(n, 4, n, 4).mean(axis=(1, 3))
    _blend(img, ya, xa, alpha, colour)


def upscale(img: np.ndarray, factor: int) -> np.ndarray:
    """Nearest-neighbour enlargement by an integer factor (pixels stay visible as pixels)."""
    if factor <= 1:
        return img
    return np.repeat(np.repeat(img, factor, axis=0), factor, axis=1)


def to_uint8(img: np.ndarray) -> np.ndarray:
    return np.round(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)


def canvas(height: int, width: int, colour=(1.0, 1.0, 1.0)) -> np.ndarray:
    img = np.empty((height, width, 3), np.float64)
    img[...] = colour
    return img
