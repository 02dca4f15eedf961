"""Cost of a sample inside the learned estimator's learning window against one after it, with
`tree` (which never learns) as the control: each sample index 0 .. 2 * LEARNED_UNTIL - 1 is
rendered as its own pass of the whole image, in sample order, as a render would.

    python benchmarks/learning_window_cost.py [--scenes cornell-36,many-1000]
                                              [--estimators tree,learned] [--repeats 3]

`learned-untrained` is `learned` whose tables stay untrained (every factor 1): the tree's
own choices with the window's records written, which separates what recording costs from
what the learned choices' different shadow rays cost.

Prints, per scene and estimator, the median over repeats of three costs per sample inside
the window (samples 0 .. LEARNED_UNTIL - 1) and after it, and their ratio: kernel seconds
(the launches' profiled time), wall seconds (the pass as the host sees it: the launches and,
for `learned`, what the host does with the window's outcomes and its tables) and the
process's CPU seconds (its own threads and PoCL's: the work done, which other processes on
a shared machine inflate less than they do the wall clock). Repeats take the estimators turn
about, so that a change in the machine's load falls on both alike.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_common import machine  # noqa: E402

from manylights.constants import LEARNED_UNTIL  # noqa: E402
from manylights.renderer.accumulate import Accumulator  # noqa: E402
from manylights.renderer.options import RenderOptions  # noqa: E402
from manylights.renderer.passes import DeviceScene, DeviceSums  # noqa: E402
from manylights.scene.mitsuba_xml import load_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def per_sample_seconds(r, seed: int) -> tuple[list[float], list[float], list[float]]:
    """Kernel, wall and CPU seconds of samples 0 .. 2 * LEARNED_UNTIL - 1, one pass each."""
    sums = DeviceSums(r, Accumulator(r.num_pixels))
    kernel, wall, cpu = [], [], []
    for s in range(2 * LEARNED_UNTIL):
        t0, c0 = time.perf_counter(), time.process_time()
        res = r.run_pass_sums(sums, seed, s, 1)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        kernel.append(res.kernel_seconds)
    sums.read_back()
    return kernel, wall, cpu


class Untrained:
    """`learned` with its tables kept untrained while it runs (the records still written)."""

    def __init__(self, r):
        self.r = r

    def per_sample_seconds(self, seed):
        from manylights.lights import learner
        keep = learner.Learner._set_table
        learner.Learner._set_table = lambda self, cells, rows: keep(self, cells[:0], rows[:0])
        try:
            return per_sample_seconds(self.r, seed)
        finally:
            learner.Learner._set_table = keep


def timed(r, seed):
    return r.per_sample_seconds(seed) if isinstance(r, Untrained) else per_sample_seconds(r, seed)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="cornell-36,many-1000")
    ap.add_argument("--estimators", default="tree,learned")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    print(machine())
    w = LEARNED_UNTIL
    kinds = ("kernel", "wall", "CPU")
    print(f"{'scene':12s} {'estimator':17s} " + " ".join(
        f"{k + ' ms/sample: window':>25s} {'after':>7s} {'ratio':>5s}" for k in kinds))
    for sname in args.scenes.split(","):
        scene = load_scene(ROOT / "scenes" / f"{sname}.xml")
        scene.hide_emitters = True
        ds = DeviceScene(scene)
        renderers = {e: (Untrained(ds.renderer(RenderOptions("learned")))
                         if e == "learned-untrained" else ds.renderer(RenderOptions(e)))
                     for e in args.estimators.split(",")}
        for r in renderers.values():
            timed(r, 999)                         # warm-up: the first launches compile
        runs = {e: [] for e in renderers}
        for rep in range(args.repeats):
            for e, r in renderers.items():
                runs[e].append(timed(r, rep))
        for e, rr in runs.items():
            cells = []
            for which in range(len(kinds)):
                inside = statistics.median(sum(x[which][:w]) / w for x in rr)
                after = statistics.median(sum(x[which][w:]) / w for x in rr)
                cells.append(f"{inside * 1e3:25.2f} {after * 1e3:7.2f} {inside / after:5.2f}")
            print(f"{sname:12s} {e:17s} " + " ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
