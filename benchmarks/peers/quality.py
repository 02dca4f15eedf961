"""Reading an error-against-time curve, and a renderer's agreement with a shared reference.
Pure numpy (tested in tests/benchmarks/test_peers.py)."""

from __future__ import annotations

import math

import numpy as np

from manylights.analysis.metrics import EPS, expected_relmse, relmse


def error_at(seconds, errors, t: float) -> float | None:
    """relMSE at time t on the log-log line through the two measured points around it
    (exact for a power law error = c t^-a); None when t is outside the measured times:
    nothing is extrapolated."""
    pts = sorted(zip(seconds, errors))
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if t0 <= t <= t1 and t1 > t0 and e0 > 0 and e1 > 0:
            f = (math.log(t) - math.log(t0)) / (math.log(t1) - math.log(t0))
            return math.exp(math.log(e0) + f * (math.log(e1) - math.log(e0)))
    return None


def agreement(a, b, ref: dict, b_variance_ratio: float = 1.0) -> dict:
    """A renderer's longest render `a` against the shared reference (`ref` has 'mean' and
    'variance', the per-pixel variance of its mean). Two independent renders a, b give the
    renderer's own noise: E[(a - b)^2] = var(a) (1 + r) with r = var(b) / var(a)
    (`b_variance_ratio`: 1 for equal spp, 2 when b has half a's spp and the variance goes
    as 1 / spp), so a's noise is mean((a - b)^2 / (ref^2 + eps)) / (1 + r) (relMSE's own
    denominators); what relMSE(a, ref) has beyond that noise and the reference's expected
    relMSE is the bias floor (zero within noise for an unbiased renderer of the same
    image). The mean ratio per channel shows a units or colour mismatch directly."""
    r = np.asarray(ref["mean"], np.float64)
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    noise = float(np.mean((a - b) ** 2 / (r * r + EPS))) / (1.0 + b_variance_ratio)
    ref_err = expected_relmse(ref["variance"], r)
    total = relmse(a, r)
    return {"relmse_vs_ref": total, "own_noise": noise, "reference_noise": ref_err,
            "bias_floor": total - noise - ref_err,
            "mean_ratio": [float(a[..., c].mean() / r[..., c].mean()) for c in range(a.shape[-1])]}
