"""How close a variance plan's allocation comes to the best one, in samples (no timing).

For one estimator on one scene, a long render gives each pixel's per-sample relative
variance a_i (the "truth"); the relMSE of an allocation n_i is then mean(a_i / n_i), and its
efficiency is that relMSE x mean(n_i) over uniform's, mean(a_i): 1 is no gain, lower is
better. Printed for:
- the best per-pixel allocation (n_i proportional to sqrt(a_i): (mean sqrt a)^2 / mean a);
- 8 regions cut at the plan's quantiles of the true a_i, each with its true mean (the best
  a map of 8 regions can do);
- what a plan does: the map from a pilot's own estimate (pilot_spp samples, smoothed), the
  regions' samples from the pilot's estimate of their mean, floors at the pilot's count;
  and with `rounds` 2 and 3, each later round re-estimating every pixel from its own
  samples (taken from full renders of the same seed, which are the same samples) with the
  library's allocate_levels; without and with a defensive floor of a quarter of the budget
  (VarianceMap.floor_share).

    python benchmarks/allocation_efficiency.py [--scene cornell-36] [--size 128]
        [--estimator ris --candidates 2] [--truth-spp 1024] [--budgets 16 32 64 128]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from selective_benefit import SCENES, set_size  # noqa: E402

from manylights.selective.allocation import allocate_levels  # noqa: E402
from manylights.renderer.options import RenderOptions  # noqa: E402
from manylights.selective.maps import relative_variance, variance_map  # noqa: E402
from manylights.renderer.passes import DeviceScene  # noqa: E402
from manylights.renderer.loop import render  # noqa: E402

QUANTILES = (0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98)


class Samples:
    """Per-pixel per-sample relative variance after the first n samples of seed `seed`."""

    def __init__(self, scene, renderer, seed):
        self.scene, self.renderer, self.seed, self.cache = scene, renderer, seed, {}

    def relvar(self, n: int) -> np.ndarray:
        if n not in self.cache:
            r = render(self.scene, spp=n, seed=self.seed, renderer=self.renderer)
            self.cache[n] = relative_variance(r.mean, r.variance) * n
        return self.cache[n]

    def at_counts(self, counts: np.ndarray) -> np.ndarray:
        out = np.zeros(counts.shape)
        for n in np.unique(counts):
            m = counts == n
            out[m] = self.relvar(int(n))[m]
        return out


def efficiency(a: np.ndarray, n: np.ndarray) -> float:
    # A pixel with no variance needs no samples (n = 0 there: no error either).
    err = np.divide(a, n, out=np.zeros_like(a, dtype=np.float64), where=n > 0)
    return float(err.mean() * n.mean() / a.mean())


def plan(samples: Samples, budget: float, pilot_spp: int, smooth: int, rounds: int,
         floor_share: float = 0.0):
    """Per-pixel counts of a plan of `rounds` rounds (no trial: one estimator), every pixel
    first raised to floor_share of the budget."""
    counts = np.full(samples.relvar(pilot_spp).shape, pilot_spp, np.int64)
    counts = np.maximum(counts, int(np.ceil(floor_share * budget)))
    est = samples.at_counts(counts)
    for r in range(1, rounds + 1):
        s = smooth if r == 1 else max(smooth - 1, min(smooth, 1))
        level = variance_map(est, QUANTILES, s).ravel()
        share = (budget * counts.size - counts.sum()) / (rounds - r + 1)
        counts = allocate_levels(level, est.ravel(), np.ones(counts.size), counts.ravel(),
                                 share).reshape(counts.shape)
        est = samples.at_counts(counts)
    return counts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="cornell-36", choices=list(SCENES))
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--estimator", default="ris")
    ap.add_argument("--candidates", type=int, default=2)
    ap.add_argument("--truth-spp", type=int, default=1024)
    ap.add_argument("--pilot-spp", type=int, default=4)
    ap.add_argument("--smooth", type=int, default=2)
    ap.add_argument("--budgets", type=float, nargs="+", default=[16, 32, 64, 128])
    args = ap.parse_args(argv)
    scene = SCENES[args.scene]()
    set_size(scene, args.size)
    options = RenderOptions(args.estimator, candidates=args.candidates)
    renderer = DeviceScene(scene).renderer(options)
    truth = Samples(scene, renderer, seed=99).relvar(args.truth_spp)
    print(f"{args.scene} {scene.sensor.width}x{scene.sensor.height}, {args.estimator} "
          f"(candidates {args.candidates}), truth {args.truth_spp} spp: relMSE x samples "
          f"over uniform's (1 = no gain)")
    out = {"best_per_pixel": float(np.sqrt(truth).mean() ** 2 / truth.mean())}
    print(f"  best per pixel: {out['best_per_pixel']:.3f}")
    oracle = variance_map(truth, QUANTILES, 0)
    means = {j: truth[oracle == j].mean() for j in np.unique(oracle)}
    n = np.vectorize(lambda j: np.sqrt(means[j]))(oracle)
    out["true_regions"] = efficiency(truth, n)
    print(f"  8 regions of the true variance: {out['true_regions']:.3f}")
    samples = Samples(scene, renderer, seed=5)
    print(f"  plan, pilot {args.pilot_spp} spp, smooth {args.smooth}:  " + "  ".join(
        f"budget {b:g}" for b in args.budgets))
    for share in (0.0, 0.25):
        for rounds in (1, 2, 3):
            effs = [efficiency(truth, plan(samples, b, args.pilot_spp, args.smooth, rounds,
                                           share)) for b in args.budgets]
            out[f"rounds_{rounds}" + ("" if share == 0 else f"_floor_{share:g}")] = effs
            print(f"    rounds {rounds}, floor_share {share:g}: " +
                  "  ".join(f"{e:10.3f}" for e in effs))
    return out


if __name__ == "__main__":
    main()
