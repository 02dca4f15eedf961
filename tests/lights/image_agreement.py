"""Do two renders (or a render and an exact image) have the same expectation? Z-tests per
tile and channel, and per channel over the whole image, as one family at level `alpha`
(half of it to each part, Sidak-corrected within each).

A tile's own variance estimate is no good with heavy-tailed samples (few lights chosen rarely
but bright when chosen, as `uniform` does among 1000 lights of four decades of power): a tile
that happens to miss the rare bright samples has both a low mean and a low variance estimate,
so its z-score runs far into the negative tail (|z| 4 to 7 on correct renders, in 13 of 40
seeds at 64 spp). Each image's tile variance is therefore pooled: the larger of the tile's own
estimate and the mean of the estimates of its 3 x 3 neighbourhood of tiles, nine times the
samples and nearly independent of the tile's own mean. Larger is conservative: where the
variance changes between tiles the test loses power there, it never gains false alarms.

The whole-image z uses every pixel's own variance (thousands of samples per tile, hundreds of
thousands per image). Its relative standard error `rel_se` says what it resolves: a relative
bias b is detected with probability 0.9 when b > (z_crit + 1.28) rel_se.
"""

from __future__ import annotations

from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from manylights.analysis.stats import sidak_alpha, tile_means

POWER_Z = NormalDist().inv_cdf(0.9)   # 1.28: the shift a test detects with probability 0.9


def z_crit(alpha: float, num_tests: int) -> float:
    """Two-sided critical |z| of one of `num_tests` tests at family level alpha (Sidak)."""
    return NormalDist().inv_cdf(1.0 - sidak_alpha(alpha, num_tests) / 2.0)


def pooled_tile_variance(var: np.ndarray, tile: int) -> np.ndarray:
    """(TH, TW, C) variance of each tile's mean from per-pixel variances of pixel means: the
    larger of the tile's own and the mean over its 3 x 3 neighbourhood (fewer at edges)."""
    own = tile_means(var, tile) / (tile * tile)
    padded = np.pad(own, ((1, 1), (1, 1), (0, 0)))
    count = np.pad(np.ones(own.shape[:2]), 1)
    th, tw = own.shape[:2]
    total = sum(padded[i:i + th, j:j + tw] for i in range(3) for j in range(3))
    n = sum(count[i:i + th, j:j + tw] for i in range(3) for j in range(3))
    return np.maximum(own, total / n[..., None])


@dataclass
class Agreement:
    tile_z: np.ndarray        # (TH, TW, C)
    tile_crit: float
    whole_z: np.ndarray       # (C,)
    whole_crit: float
    rel_se: np.ndarray        # (C,) standard error of the whole-image difference / the mean

    @property
    def tile_failures(self) -> int:
        return int((np.abs(self.tile_z) > self.tile_crit).sum())

    @property
    def passed(self) -> bool:
        return self.tile_failures == 0 and bool(np.all(np.abs(self.whole_z) <= self.whole_crit))

    def detectable_bias(self) -> float:
        """The relative bias of the whole image this comparison detects with probability 0.9."""
        return float((self.whole_crit + POWER_Z) * self.rel_se.max())

    def __str__(self) -> str:
        worst = float(np.abs(self.tile_z).max()) if self.tile_z.size else 0.0
        return (f"{self.tile_failures}/{self.tile_z.size} tiles beyond |z| {self.tile_crit:.2f} "
                f"(worst {worst:.2f}); whole image z {np.round(self.whole_z, 2).tolist()} "
                f"(bound {self.whole_crit:.2f}, relative SE {np.round(100 * self.rel_se, 3).tolist()} %)")


def compare(mean_a, var_a, mean_b, var_b=None, tile: int = 8, alpha: float = 0.01) -> Agreement:
    """Render a (mean and variance of the pixel means) against render b, or against an exact
    image b when var_b is None. Tiles where both have variance 0 must match exactly."""
    mean_a, var_a, mean_b = (np.asarray(x, np.float64) for x in (mean_a, var_a, mean_b))
    var_b = np.zeros_like(mean_b) if var_b is None else np.asarray(var_b, np.float64)
    diff = tile_means(mean_a, tile) - tile_means(mean_b, tile)
    sd = np.sqrt(pooled_tile_variance(var_a, tile) + pooled_tile_variance(var_b, tile))
    with np.errstate(divide="ignore", invalid="ignore"):
        tz = np.where(sd > 0, diff / sd, np.where(diff == 0, 0.0, np.inf))
    n = mean_a.shape[0] * mean_a.shape[1]
    channels = mean_a.shape[2]
    whole_sd = np.sqrt(var_a.sum((0, 1)) + var_b.sum((0, 1))) / n
    whole_diff = mean_a.mean((0, 1)) - mean_b.mean((0, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        wz = np.where(whole_sd > 0, whole_diff / whole_sd, np.where(whole_diff == 0, 0.0, np.inf))
        rel = whole_sd / np.abs(mean_b.mean((0, 1)))
    return Agreement(tz, z_crit(alpha / 2, tz.size), wz, z_crit(alpha / 2, channels), rel)
