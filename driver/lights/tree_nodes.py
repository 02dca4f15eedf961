"""The light tree's device nodes (records.LIGHT_TREE_NODE, 32 bytes) from the builder's bounds,
and back: cl/lights/tree_descent.cl decodes them with the same float32 arithmetic.

- Boxes are quantised to 16 bits an axis in the tree's *frame* (`tree_frame`: the root box's
  lower corner and a step of 1/65535 of its extent, rounded up), corners rounded outward;
  each corner is then decoded here exactly as the device decodes it (origin + q * step in
  float32, no fused multiply-add) and moved one step further out wherever the rounding left
  a light outside, so the decoded box contains the float32 box of the lights below.
- The normal cone's axis is stored as 16-bit signed-normalised components, rounded toward
  zero (so |w| <= 1: the device uses it unnormalised, and a shorter axis only weakens its
  box test); the angle between the stored axis and the true one widens the half-angle, so
  every light's normal stays within theta_o of the stored axis. Axis-aligned axes are exact.
- The power is the upper half of its float32 (bfloat16, rounded to nearest, kept in the
  positive normal range): the importance only ranks nodes, and sample and pmf read the same
  value.
- `child` > 0 names an interior node's first child (the root, 0, is nobody's child);
  `child` <= 0 is a leaf of light -child - 1 (-1: the dummy leaf of a tree without lights).
"""

from __future__ import annotations

import numpy as np

from manylights.renderer.records import LIGHT_TREE_NODE_DTYPE

QUANTA = 65535                 # the largest box coordinate
AXIS_ONE = 32767               # the stored axis component of 1
FRAME_FLOATS = 8               # origin x, y, z, 0, step x, y, z, magnitude

_F32_MIN = float(np.finfo(np.float32).tiny)
_F32_MAX = float(np.finfo(np.float32).max)
_AXIS_SCALE = np.float32(1.0) / np.float32(AXIS_ONE)   # the device's 1.0f / 32767.0f

# Decoded nodes, for tests and the float64 reference (manylights.lights.tree_reference).
DECODED_DTYPE = np.dtype([("lo", "<f4", (3,)), ("hi", "<f4", (3,)), ("w", "<f4", (3,)),
                          ("phi", "<f4"), ("cos_theta_o", "<f4"), ("sin_theta_o", "<f4"),
                          ("child", "<i4"), ("is_leaf", "?")])


def round_down_f32(x):
    y = x.astype(np.float32)
    return np.where(y.astype(np.float64) > x, np.nextafter(y, np.float32(-np.inf)), y)


def round_up_f32(x):
    y = x.astype(np.float32)
    return np.where(y.astype(np.float64) < x, np.nextafter(y, np.float32(np.inf)), y)


def sin_of_cos(cos_o):
    """float32 sine of the angles whose float32 cosines are cos_o, from float64."""
    c = np.asarray(cos_o, np.float64)
    return np.sqrt(np.maximum((1.0 - c) * (1.0 + c), 0.0)).astype(np.float32)


def _next_up(x):
    return np.nextafter(x, np.float32(np.inf))


def tree_frame(root_lo, root_hi) -> np.ndarray:
    """(8,) float32: origin (the root box's lower corner), 0, step per axis, and the largest
    coordinate magnitude of the decoded root box."""
    lo = np.asarray(root_lo, np.float32)
    hi = np.asarray(root_hi, np.float32)
    ext = hi.astype(np.float64) - lo.astype(np.float64)
    step = (ext / QUANTA * (1.0 + 1e-6)).astype(np.float32)
    step = np.where(step.astype(np.float64) * QUANTA < ext, _next_up(step), step)
    frame = np.zeros(FRAME_FLOATS, np.float32)
    frame[0:3] = lo
    frame[4:7] = np.where(ext > 0, step, 0.0)
    top = decode_coordinates(np.full((1, 3), QUANTA, np.uint16), frame)[0]
    assert np.all(top >= hi), "tree frame does not reach the root box"
    frame[7] = max(np.abs(lo).max(), np.abs(top).max())
    return frame


def decode_coordinates(q, frame) -> np.ndarray:
    """(K, 3) float32 box corners of quantised ones, as the device computes them."""
    origin = np.asarray(frame[0:3], np.float32)
    step = np.asarray(frame[4:7], np.float32)
    return np.asarray(q).astype(np.float32) * step + origin


def quantise_boxes(lo, hi, frame):
    """(K, 3) float32 corners -> (K, 3) uint16 corners whose decoding contains [lo, hi]."""
    lo = np.asarray(lo, np.float32)
    hi = np.asarray(hi, np.float32)
    origin = frame[0:3].astype(np.float64)
    step = frame[4:7].astype(np.float64)
    safe = np.where(step > 0, step, 1.0)
    q_lo = np.where(step > 0, np.floor((lo - origin) / safe), 0.0)
    q_hi = np.where(step > 0, np.ceil((hi - origin) / safe), 0.0)
    q_lo = np.clip(q_lo, 0, QUANTA).astype(np.int64)
    q_hi = np.clip(q_hi, 0, QUANTA).astype(np.int64)
    while True:                       # at most a step or two: float32 rounding of the decode
        bad = decode_coordinates(q_lo, frame) > lo
        if not bad.any():
            break
        q_lo -= bad
    while True:
        bad = decode_coordinates(q_hi, frame) < hi
        if not bad.any():
            break
        q_hi += bad
    assert q_lo.min(initial=0) >= 0 and q_hi.max(initial=0) <= QUANTA
    return q_lo.astype(np.uint16), q_hi.astype(np.uint16)


def encode_axes(w):
    """(K, 3) unit axes (float64) -> (K, 3) int16, and the (K,) angle in radians between each
    axis and its decoding."""
    w = np.asarray(w, np.float64)
    s = np.trunc(w * AXIS_ONE).astype(np.int16)
    d = decode_axes(s).astype(np.float64)
    cross = np.linalg.norm(np.cross(w, d), axis=-1)
    dot = np.einsum("...i,...i->...", w, d)
    return s, np.arctan2(cross, dot)


def decode_axes(s) -> np.ndarray:
    return np.asarray(s).astype(np.float32) * _AXIS_SCALE


def phi_bits(phi) -> np.ndarray:
    """(K,) positive powers (float64) -> the upper 16 bits of their float32, rounded to
    nearest (ties to even), kept within the positive normal range."""
    u = np.clip(np.asarray(phi, np.float64), _F32_MIN, _F32_MAX).astype(np.float32)
    u = u.view(np.uint32).astype(np.uint64)
    r = (u + 0x7FFF + ((u >> 16) & 1)) >> 16
    return np.clip(r, 0x0080, 0x7F7F).astype(np.uint16)


def phi_values(bits) -> np.ndarray:
    return (np.asarray(bits).astype(np.uint32) << 16).view(np.float32)


def child_field(child, is_leaf) -> np.ndarray:
    """The stored `child` of nodes whose first child or light is `child`."""
    child = np.asarray(child, np.int64)
    return np.where(is_leaf, -child - 1, child).astype(np.int32)


def decoded(nodes: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """DECODED_DTYPE (K,) of device nodes: the bounds the device computes with."""
    out = np.zeros(nodes.shape[0], DECODED_DTYPE)
    out["lo"] = decode_coordinates(nodes["lo"], frame)
    out["hi"] = decode_coordinates(nodes["hi"], frame)
    out["w"] = decode_axes(nodes["w"])
    out["phi"] = phi_values(nodes["phi"])
    out["cos_theta_o"] = nodes["cos_theta_o"]
    out["sin_theta_o"] = nodes["sin_theta_o"]
    leaf = nodes["child"] <= 0
    out["is_leaf"] = leaf
    out["child"] = np.where(leaf, -nodes["child"].astype(np.int64) - 1, nodes["child"])
    return out


def pack_nodes(lo, hi, w, theta, phi, child, is_leaf, frame, out=None) -> np.ndarray:
    """Device nodes of float32 boxes lo, hi (K, 3), unit cone axes w (K, 3) and half-angles
    theta (K,) (float64), powers phi (K,) (float64), and first children or lights `child`
    (K,) with is_leaf (K,)."""
    nodes = np.zeros(len(child), LIGHT_TREE_NODE_DTYPE) if out is None else out
    nodes["lo"], nodes["hi"] = quantise_boxes(lo, hi, frame)
    nodes["w"], err = encode_axes(w)
    theta = np.asarray(theta, np.float64)
    widened = np.minimum(np.where(err > 0, theta + err * (1 + 1e-6) + 1e-9, theta), np.pi)
    cos_o = np.clip(round_down_f32(np.cos(widened)), -1.0, 1.0)
    nodes["cos_theta_o"] = cos_o
    nodes["sin_theta_o"] = sin_of_cos(cos_o)
    nodes["phi"] = phi_bits(phi)
    nodes["child"] = child_field(child, is_leaf)
    return nodes
