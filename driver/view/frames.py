"""A viewer frame: the image so far as the page's float32 layers (linear RGB, relative
variance of the mean, samples per pixel), its numbers (spp, samples per second, frame time,
relMSE against a reference where there is one and as the variance estimates it), and the
float64 image with the settings it was rendered with, which an export writes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from manylights.errors import ManylightsError
from manylights.view.camera import Camera
from manylights.view.progressive import ProgressiveImage, Target


@dataclass
class Frame:
    header: dict                     # sent to the page as is (JSON)
    layers: dict[str, bytes]         # float32, row-major
    mean: np.ndarray = field(repr=False)
    variance: np.ndarray = field(repr=False)
    samples: np.ndarray = field(repr=False)
    target: Target = field(repr=False)
    camera: Camera = field(repr=False)


def make_frame(image: ProgressiveImage, target: Target, camera: Camera, *, number: int,
               run: dict, version: int, t: float, loop, seconds: float,
               reference: np.ndarray | None) -> Frame:
    """The frame of `image` after a frame's pass loop `loop` (a LoopResult) of `seconds`,
    when `run` has rendered for `t` seconds. relMSE is measured only while the camera is the scene file's
    (the reference's)."""
    from manylights.selective.maps import relative_variance
    mean, var, samples = image.image()
    relvar = relative_variance(mean, var)
    relmse = None
    if reference is not None and not camera.moved:
        from manylights.analysis.metrics import relmse as relmse_of
        relmse = relmse_of(mean, reference)
    spp = image.next
    h, w = samples.shape
    header = {
        "type": "frame", "number": number, "run": run["id"], "label": run["label"],
        "version": version, "t": t, "frame_seconds": seconds,
        "samples": int(loop.tally.samples),
        "samples_per_second": loop.tally.samples / seconds if seconds > 0 else 0.0,
        "spp_min": int(spp.min()), "spp_max": int(spp.max()), "spp_mean": float(spp.mean()),
        "relmse": relmse, "est_relmse": float(relvar.mean()),
        "converged": not loop.partial and image.converged(target),
        "partial": bool(loop.partial), "nonfinite": int(image.acc.nonfinite),
        "width": w, "height": h,
    }
    layers = {"rgb": mean.astype(np.float32).tobytes(),
              "variance": relvar.astype(np.float32).tobytes(),
              "spp": samples.astype(np.float32).tobytes()}
    return Frame(header, layers, mean, var, samples, target, camera)


def read_reference(path, width: int, height: int) -> np.ndarray | None:
    """The R, G, B of a reference EXR as (H, W, 3) float64, checked against the image."""
    if path is None:
        return None
    from manylights.renderer.output import read_exr
    channels, _ = read_exr(path)
    if not all(c in channels for c in "RGB"):
        raise ManylightsError(f"{path}: a reference needs R, G and B channels")
    ref = np.stack([channels[c] for c in "RGB"], axis=-1).astype(np.float64)
    if ref.shape[:2] != (height, width):
        raise ManylightsError(f"{path}: the reference is {ref.shape[1]}x{ref.shape[0]}, "
                              f"the image {width}x{height}")
    if not np.isfinite(ref).all():
        raise ManylightsError(f"{path}: the reference has non-finite values")
    return ref
