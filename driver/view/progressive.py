"""The viewer's image: passes scheduled a frame at a time over the selective scheduler
(manylights.selective.jobs.render_jobs, and so the one pass loop), so that a frame shows
every pass merged so far and a change restarts only the pixels it touches.

Each pixel's samples are those of one (options, seed, camera) - its region's - with sample
indices 0 .. next - 1, merged in float64 in sample order: at any frame a region's pixels are
bit for bit those of a full render with the region's options at that many samples, and a
pixel whose region, options or camera change starts again from sample 0. A frame takes each
region from its least sampled pixels' count up by `increment` samples (at most to its
spp); pixels with equal counts form one job, so a work-group runs one estimator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manylights.renderer.accumulate import Accumulator
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.renderer.passloop import LoopResult
from manylights.selective.jobs import Job, job_pass_size, render_jobs
from manylights.selective.maps import region_pixels
from manylights.view.camera import upload_camera
from manylights.view.regions import RegionSettings

_FIELDS = ("sum", "sum_sq", "count")


def learns(options) -> bool:
    from manylights.lights.registry import get
    return get(options.estimator).learns


@dataclass(frozen=True)
class Target:
    """What the image should be: the region map (never changed in place), each region's
    settings, the seed, and `generation`, which changes whenever the camera moves or a
    restart is asked for (every pixel then starts again)."""
    ids: np.ndarray
    table: dict
    seed: int
    generation: int


class ProgressiveImage:
    """The accumulators of a viewer's image on a DeviceScene, and which samples each pixel
    holds. Used from one thread (the viewer's render thread)."""

    def __init__(self, device_scene: DeviceScene):
        self.ds = device_scene
        sensor = device_scene.scene.sensor
        self.width, self.height = sensor.width, sensor.height
        n = self.width * self.height
        self.acc = Accumulator(n)
        self.next = np.zeros(n, np.int64)      # each pixel's next sample index
        self.owner = np.full(n, -1, np.int64)  # which key its samples are of (-1: none)
        self._keys: dict[tuple, int] = {}
        self.renderers: dict = {}              # every Renderer made, by options
        self._groups_of = None
        self._groups = {}
        self._applied: dict = {}                 # the regions' pixels when last applied

    def renderer(self, options) -> Renderer:
        r = self.renderers.get(options)
        if r is None:
            r = self.renderers[options] = self.ds.renderer(options)
        return r

    def move_camera(self, sensor) -> None:
        """Render from `sensor` from now on (the caller changes Target.generation too)."""
        upload_camera(self.ds, self.renderers.values(), sensor)

    def _key(self, s: RegionSettings, t: Target) -> int:
        return self._keys.setdefault((s.options, t.seed, t.generation), len(self._keys))

    def groups(self, ids: np.ndarray) -> dict[int, np.ndarray]:
        """Each region's pixels in tile order (kept while the map is the same array)."""
        if self._groups_of is not ids:
            self._groups = region_pixels(ids)
            self._groups_of = ids
        return self._groups

    def apply(self, t: Target) -> int:
        """Start again every pixel whose samples are not of its region's (options, seed,
        generation), or that has more than its region's spp; the number of such pixels."""
        lut = np.full(int(t.ids.max()) + 1, -1, np.int64)
        cap = np.zeros(len(lut), np.int64)
        for rid, s in t.table.items():
            if rid < len(lut):
                lut[rid] = self._key(s, t)
                cap[rid] = s.spp
        flat = t.ids.ravel()
        want = lut[flat]
        stale = (self.owner != want) | (self.next > cap[flat])
        groups = self.groups(t.ids)
        for rid, pixels in groups.items():
            # An estimator that learns keeps one state per render of a pixel list (Renderer
            # and manylights.lights.learned): its region is rendered whole, every pixel from
            # sample 0 together, so that the state is that of a render of the region.
            if learns(t.table[rid].options) and (
                    stale[pixels].any() or not np.array_equal(pixels, self._applied.get(rid))):
                stale[pixels] = True
        self._applied = groups
        n = int(stale.sum())
        if n:
            for name in _FIELDS:
                getattr(self.acc, name)[stale] = 0
            self.next[stale] = 0
            self.owner[stale] = want[stale]
        return n

    def jobs(self, t: Target, increment: int, pass_size: int | None = None) -> list[Job]:
        """This frame's jobs: in each region, the pixels below min(count) + increment (at
        most the region's spp) rendered up to it, one job per distinct sample count, in
        passes of at most `pass_size` samples and at most the renderer's default for that
        many pixels."""
        jobs = []
        for rid, pixels in self.groups(t.ids).items():
            s = t.table[rid]
            nxt = self.next[pixels]
            level = min(s.spp, int(nxt.min()) + increment)
            need = nxt < level
            if not need.any():
                continue
            r = self.renderer(s.options)
            for start in np.unique(nxt[need]):
                sub = np.ascontiguousarray(pixels[need & (nxt == start)])
                size = job_pass_size(r, sub, None)
                size = min(size, pass_size or size)
                if learns(s.options):
                    size = level - int(start)   # one pass: a stop never splits the region
                jobs.append(Job(rid, r, sub, level, t.seed, size, start=int(start)))
        return jobs

    def render(self, jobs: list[Job], should_stop=None) -> LoopResult:
        """Render the jobs' passes into the accumulators (stopping between passes where
        should_stop says so) and note where each pixel's samples now end."""
        out = render_jobs(jobs, self.acc, should_stop=should_stop)
        for j in jobs:
            self.next[j.pixels] = j.done
        return out

    def converged(self, t: Target) -> bool:
        """Every pixel has its region's spp."""
        return all(int(self.next[p].min()) >= t.table[rid].spp
                   for rid, p in self.groups(t.ids).items())

    def image(self):
        """(mean (H, W, 3), variance of the mean (H, W, 3), samples (H, W)), copies."""
        mean, var = self.acc.mean_and_variance()
        h, w = self.height, self.width
        return mean.reshape(h, w, 3), var.reshape(h, w, 3), self.acc.count.reshape(h, w).copy()
