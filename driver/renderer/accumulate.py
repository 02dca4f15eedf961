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
        # A learning estimator's state after these samples (lights.learned.Learner.state):
        # what resuming needs besides the sums to go on as the uninterrupted render does.
        self.learned: dict | None = None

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
            bad = ~ok if counts is None else ~ok & (counts > k)
            if counts is not None:
                ok &= counts > k
            if not ok.all():
                self.nonfinite += int(bad.sum())
                s = np.where(ok[:, None], s, 0.0)
            if pixels is None:
                self.sum += s
                self.sum_sq += s * s
                self.count += ok
            else:
                self.sum[pixels] += s
                self.sum_sq[pixels] += s * s
                self.count[pixels] += ok

    def mean(self, index=None) -> np.ndarray:
        """Per pixel (of `index`, default all) the mean of its samples, 0 with none."""
        s, c = (self.sum, self.count) if index is None else (self.sum[index], self.count[index])
        return s / np.maximum(c, 1)[:, None]

    def variance_of_mean(self, index=None) -> np.ndarray:
        """Unbiased sample variance divided by n; 0 where fewer than two samples."""
        return self.mean_and_variance(index)[1]

    def mean_and_variance(self, index=None) -> tuple[np.ndarray, np.ndarray]:
        """mean() and variance_of_mean() of the pixels `index` (default all), together."""
        if index is None:
            s, q, c = self.sum, self.sum_sq, self.count
        else:
            s, q, c = self.sum[index], self.sum_sq[index], self.count[index]
        n = c.astype(np.float64)[:, None]
        n1 = np.maximum(n, 1.0)
        m = s / n1
        # sum_sq - n m^2 can round slightly below 0 for a constant pixel: that is
        # rounding, not a negative variance, so it is taken as 0.
        d = q - n * m * m
        np.maximum(d, 0.0, out=d)
        d /= np.maximum(n - 1.0, 1.0)
        d /= n1
        d[c < 2] = 0.0
        return m, d
