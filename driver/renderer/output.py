"""Writing a render: EXR (mean, variance of the mean, sample count, metadata), sRGB PNG
preview, JSON run record. Every file is written to a temporary name beside its target and
renamed into place, so a crash never leaves a half-written image."""

from __future__ import annotations

import json
import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from manylights.errors import ManylightsError

EXR_CHANNELS = ("R", "G", "B", "variance.R", "variance.G", "variance.B", "samples")
# Run-record fields stored as EXR attributes, prefixed "manylights:".
EXR_FIELDS = ("scene", "estimator", "integrator", "spp", "spp_requested", "seed", "seconds",
              "kernel_seconds", "device", "version", "partial", "defines", "nonfinite_samples",
              "shadow_rays", "pass_size", "dropped_light_samples", "dropped_zero_distance",
              "dropped_infinite_pdf")


@contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path with the same suffix beside `path`; rename it over `path` only
    when the block finishes without an exception."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ManylightsError(f"{path}: output folder '{parent}' does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".partial{path.suffix}",
                               dir=parent)
    os.close(fd)
    try:
        yield tmp
        # mkstemp makes the file private; outputs get the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def set_attribute(spec, name: str, value) -> None:
    """An image attribute: ints that fit as ints, floats as floats, anything else as text."""
    if isinstance(value, bool):
        spec.attribute(name, int(value))
    elif isinstance(value, (int, np.integer)) and -2**31 <= int(value) < 2**31:
        spec.attribute(name, int(value))
    elif isinstance(value, (float, np.floating)):
        spec.attribute(name, float(value))
    else:
        spec.attribute(name, str(value))


def write_image(path: str, pixels: np.ndarray, channel_names, metadata: dict | None, fmt) -> None:
    """(H, W, C) pixels with named channels and attributes, written atomically."""
    import OpenImageIO as oiio
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.channelnames = tuple(channel_names)
    for k, v in (metadata or {}).items():
        set_attribute(spec, k, v)
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise ManylightsError(f"{path}: cannot write this format ({oiio.geterror()})")
        try:
            if not out.open(tmp, spec) or not out.write_image(np.ascontiguousarray(pixels)):
                raise ManylightsError(f"{path}: write failed ({out.geterror()})")
        finally:
            out.close()


def exr_metadata(meta: dict) -> dict:
    return {f"manylights:{k}": meta[k] for k in EXR_FIELDS if k in meta}


def write_exr(path, result, channels: dict | None = None, metadata: dict | None = None) -> None:
    """`channels`: extra (H, W) channels by name (e.g. `region`), after the standard ones;
    `metadata`: extra attributes by their full name, added to those of the run record."""
    import OpenImageIO as oiio
    extra = dict(channels or {})
    planes = [result.mean, result.variance, result.samples[..., None]]
    planes += [np.asarray(c, np.float64)[..., None] for c in extra.values()]
    pixels = np.concatenate(planes, axis=2).astype(np.float32)
    if not np.isfinite(pixels).all():
        raise AssertionError("non-finite value reached the EXR writer (a bug in manylights)")
    attributes = exr_metadata(result.metadata)
    attributes.update(metadata or {})
    write_image(str(path), pixels, EXR_CHANNELS + tuple(extra), attributes, oiio.FLOAT)


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of linear values in [0, 1], in float64.
    Two lines here rather than colour-science's cctf_encoding, whose import alone took 0.5 s
    of every command (tests/test_cli.py checks the two agree)."""
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def to_srgb8(rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear RGB -> 8-bit sRGB, scaled by 2^exposure; values past white are clipped (a
    display transform, not a change to the data)."""
    x = np.clip(np.asarray(rgb, np.float64) * (2.0 ** exposure), 0.0, 1.0)
    return np.round(srgb_encode(x) * 255.0).astype(np.uint8)


def write_png(path, rgb: np.ndarray, exposure: float = 0.0, metadata: dict | None = None) -> None:
    import OpenImageIO as oiio
    md = {k: str(v) for k, v in (metadata or {}).items()}  # PNG keeps string attributes only
    md["manylights:exposure"] = str(exposure)
    write_image(str(path), to_srgb8(rgb, exposure), ("R", "G", "B"), md, oiio.UINT8)


def _jsonable(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        v = float(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_json(path, record: dict) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump({k: _jsonable(v) for k, v in record.items()}, f, indent=2, sort_keys=True)
            f.write("\n")


def read_exr(path) -> tuple[dict[str, np.ndarray], dict]:
    """Channels by name (EXR may reorder them) and the manylights metadata of an EXR."""
    import OpenImageIO as oiio
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise ManylightsError(f"{path}: cannot read image ({oiio.geterror()})")
    try:
        spec = inp.spec()
        data = inp.read_image(oiio.FLOAT)
        names = list(spec.channelnames)
        meta = {a.name: a.value for a in spec.extra_attribs if a.name.startswith("manylights:")}
    finally:
        inp.close()
    if data is None:
        raise ManylightsError(f"{path}: cannot read image pixels")
    data = np.asarray(data).reshape(spec.height, spec.width, spec.nchannels)
    return {n: data[..., i] for i, n in enumerate(names)}, meta


# --- resuming a partial render ---------------------------------------------------------------
# EXR channels are half, float or uint: the float64 accumulators (sum, sum of squares) that a
# bit-identical resume needs are kept in a sidecar .npz beside the EXR, written atomically and
# named by the EXR attribute RESUME_ATTRIBUTE.
RESUME_ATTRIBUTE = "manylights:resume_file"
RESUME_VERSION = 1


def resume_path(exr_path) -> Path:
    p = Path(exr_path)
    return p.with_name(p.stem + ".resume.npz")


def write_accumulators(path, acc, record: dict) -> None:
    """Write an Accumulator and the run identity `record` (JSON-able: seed, next sample index,
    options, scene hash, size) to `path` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            learned = {f"learned_{k}": v for k, v in (acc.learned or {}).items()}
            np.savez(f, sum=acc.sum, sum_sq=acc.sum_sq, count=acc.count,
                     nonfinite=np.int64(acc.nonfinite),
                     record=np.array(json.dumps(dict(record, version=RESUME_VERSION),
                                                sort_keys=True)), **learned)


def read_accumulators(path):
    """(Accumulator, record) from a file of write_accumulators."""
    from manylights.renderer.accumulate import Accumulator
    try:
        with np.load(path, allow_pickle=False) as z:
            s, s2, count = z["sum"], z["sum_sq"], z["count"]
            nonfinite = int(z["nonfinite"])
            record = json.loads(str(z["record"]))
            learned = {k[len("learned_"):]: z[k] for k in z.files if k.startswith("learned_")}
    except (OSError, KeyError, ValueError) as e:
        raise ManylightsError(f"{path}: cannot read the resume accumulators ({e})") from None
    if (s.dtype != np.float64 or s2.dtype != np.float64 or s.ndim != 2 or s.shape != s2.shape
            or count.shape != (s.shape[0],) or record.get("version") != RESUME_VERSION):
        raise ManylightsError(f"{path}: not a manylights resume file of version {RESUME_VERSION}")
    acc = Accumulator(s.shape[0], s.shape[1])
    acc.sum[...] = s
    acc.sum_sq[...] = s2
    acc.count[...] = count
    acc.nonfinite = nonfinite
    acc.learned = learned or None
    return acc, record
