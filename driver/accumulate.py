"""Per-pixel accumulators, merged in float64 on the host in sample order.

Samples are added one sample index at a time, so the sums do not depend on how samples were
grouped into passes: the same seed gives the same image bit for bit whatever the pass size.
A non-finite sample is a bug; it is counted and reported, and kept out of the sums so that no
NaN or Inf reaches an output.
"""

from __future__ import annotations

import numpy as np


class Accumulator:
    def __init__(self, num_pixels: int, channels: int = 3):
        self.sum = np.zeros((num_pixels, channels), np.float64)
        self.sum_sq = np.zeros((num_pixels, channels), np.float64)
        self.count = np.zeros(num_pixels, np.int64)
        self.nonfinite = 0

    @property
    def num_pixels(self) -> int:
        return self.sum.shape[0]

    def add(self, samples: np.ndarray, pixels: np.ndarray | None = None,
            counts: np.ndarray | None = None) -> None:
        """samples: (k, P, C) float32, sample-major; pixels: (P,) indices (None: all);
        counts: (P,) how many of its k samples each pixel has (None: all k; the rest of its
        slots are not samples)."""
        for k, s in enumerate(samples):
            s = s.astype(np.float64)
            ok = np.isfinite(s).all(axis=1)
            if counts is not None:
                here = counts > k
                self.nonfinite += int((~ok & here).sum())
                ok &= here
                if not ok.all():
                    s = np.where(ok[:, None], s, 0.0)
            elif not ok.all():
                self.nonfinite += int((~ok).sum())
                s = np.where(ok[:, None], s, 0.0)
            if pixels is None:
                self.sum += s
                self.sum_sq += s * s
                self.count += ok
            else:
                self.sum[pixels] += s
                self.sum_sq[pixels] += s * s
                self.count[pixels] += ok

    def mean(self) -> np.ndarray:
        n = np.maximum(self.count, 1)[:, None]
        return self.sum / n

    def variance_of_mean(self) -> np.ndarray:
        """Unbiased sample variance divided by n; 0 where fewer than two samples."""
        n = self.count[:, None].astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            m = self.sum / n
            # sum_sq - n m^2 can round slightly below 0 for a constant pixel: that is
            # rounding, not a negative variance, so it is taken as 0.
            s2 = np.maximum(self.sum_sq - n * m * m, 0.0) / (n - 1.0)
            v = s2 / n
        return np.where(n >= 2, v, 0.0)
