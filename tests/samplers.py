"""Running a light sampler's sample and pmf on the device for given shading points, through
the same program a render uses plus a small test kernel."""

import numpy as np
import pyopencl as cl

from manylights.constants import (LEARNED_CELLS, LEARNED_FACTOR_MIN, LEARNED_FACTOR_ONE,
                                  LEARNED_NODES)

from manylights.lights.structures import build_structures
from manylights.renderer.layout import scene_initialiser
from manylights.renderer.records import light_records
from manylights.renderer.program import device_options, render_program_spec
from manylights.renderer.options import RenderOptions
from manylights.renderer.scene_params import scene_view

# The scene a light sampler reads; the Scene's other fields are NULL (scene_params.scene_view).
VIEW = scene_view(["lights", "alias", "tree", "tree_frame", "tree_trails", "cdf", "num_lights",
                   "learned_light_group", "learned_grid", "learned_rows", "learned_table"])

KERNEL = """
inline ShadingPoint test_point(global const float *points, int k)
{
    ShadingPoint sp;
    sp.p = vload3(0, points + 9 * k);
    sp.n = vload3(0, points + 9 * k + 3);
    sp.albedo = vload3(0, points + 9 * k + 6);
    sp.wo = sp.n;
    sp.material = 0;
    return sp;
}

/* Work-item (k, j): `per_item` samples at point k, sample indices j * per_item + i. */
kernel void sample_lights(@PARAMS@, global const float *points, uint items_per_point,
                          uint per_item, uint seed, global int *chosen, global float *pmf)
{
    uint g = get_global_id(0);
    int k = g / items_per_point;
    uint j = g % items_per_point;
    Scene s = @FILL_G@;
    ShadingPoint sp = test_point(points, k);
    for (uint i = 0; i < per_item; ++i) {
        uint idx = j * per_item + i;
        Rng r = rng_init(seed, 7u, (uint)k, idx);
        LightChoice c = light_sampler_sample(&s, &sp, rng_next2(&r));
        size_t o = (size_t)g * per_item + i;
        chosen[o] = c.light;
        pmf[o] = c.pmf;
    }
}

kernel void light_pmfs(@PARAMS@, global const float *points, global float *pmf)
{
    int k = get_global_id(0), l = get_global_id(1);
    Scene s = @FILL_0@;
    ShadingPoint sp = test_point(points, k);
    pmf[k * num_lights + l] = light_sampler_pmf(&s, &sp, l);
}
""".replace("@PARAMS@", VIEW.c_params()).replace(
    "@FILL_G@", scene_initialiser(VIEW.params, "g")).replace(
    "@FILL_0@", scene_initialiser(VIEW.params, "0"))


class SamplerHarness:
    def __init__(self, ctx, scene, estimator, learned_seed=0):
        self.ctx = ctx
        self.queue = cl.CommandQueue(ctx)
        self.scene = scene
        spec = render_program_spec(scene, RenderOptions(estimator=estimator, mis=False))
        self.program = cl.Program(ctx, spec.source() + '\n#line 1 "test-kernel"\n' + KERNEL).build(
            options=spec.options + device_options(ctx) + ["-Werror"])
        self.cdf_scratch = spec.has("CDF_SCRATCH")
        # Fetched once: each `program.name` makes a new kernel object.
        self._sample_kernel = cl.Kernel(self.program, "sample_lights")
        self._pmfs_kernel = cl.Kernel(self.program, "light_pmfs")
        mf = cl.mem_flags
        ro = mf.READ_ONLY | mf.COPY_HOST_PTR
        self.n = len(scene.lights)
        dummy = cl.Buffer(ctx, ro, hostbuf=np.zeros(1, np.int32))
        self.values = {p.name: dummy for p in VIEW.params if p.buffer}
        self.values["lights"] = cl.Buffer(ctx, ro, hostbuf=light_records(scene.lights))
        for k, a in build_structures(scene, spec.structures).items():
            if k in self.values:
                self.values[k] = cl.Buffer(ctx, ro, hostbuf=np.ascontiguousarray(a))
        self.values["num_lights"] = self.n
        if "learned" in spec.structures:
            # A frozen learned state: 64 rows of factors drawn at random over their range,
            # each cell on one of them at random.
            rng = np.random.default_rng(learned_seed)
            self.set_learned_table(
                rng.integers(LEARNED_FACTOR_MIN, LEARNED_FACTOR_ONE + 1, (64, LEARNED_NODES),
                             dtype=np.uint8),
                rng.integers(0, 64, LEARNED_CELLS, dtype=np.int32))

    def set_learned_table(self, table, row_of=None):
        """The learned estimator's factors: rows ((R, LEARNED_NODES) uint8) and each cell's
        row ((LEARNED_CELLS,) int32; default every cell on row 0)."""
        mf = cl.mem_flags
        if row_of is None:
            row_of = np.zeros(LEARNED_CELLS, np.int32)
        self.values["learned_table"] = cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR,
                                                 hostbuf=np.ascontiguousarray(table, np.uint8))
        self.values["learned_rows"] = cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR,
                                                hostbuf=np.ascontiguousarray(row_of, np.int32))

    def _points(self, points):
        mf = cl.mem_flags
        pts = np.ascontiguousarray(points, np.float32).reshape(-1)
        return cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pts)

    def sample(self, points, samples_per_point, seed=1, per_item=256):
        """(P, S) chosen light indices and their pmfs."""
        p = len(points)
        items = samples_per_point // per_item
        assert items * per_item == samples_per_point
        total = p * samples_per_point
        chosen = np.empty(total, np.int32)
        pmf = np.empty(total, np.float32)
        mf = cl.mem_flags
        bc, bp = (cl.Buffer(self.ctx, mf.WRITE_ONLY, a.nbytes) for a in (chosen, pmf))
        scratch = cl.Buffer(self.ctx, mf.READ_WRITE,
                            4 * max(1, p * items * self.n if self.cdf_scratch else 1))
        self._sample_kernel(
            self.queue, (p * items,), None, *VIEW.args({**self.values, "cdf": scratch}),
            self._points(points), np.uint32(items), np.uint32(per_item), np.uint32(seed), bc, bp)
        cl.enqueue_copy(self.queue, chosen, bc)
        cl.enqueue_copy(self.queue, pmf, bp)
        return chosen.reshape(p, -1), pmf.reshape(p, -1)

    def pmfs(self, points):
        """(P, N) pmf(point, light) for every light."""
        p = len(points)
        out = np.empty((p, self.n), np.float32)
        buf = cl.Buffer(self.ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
        self._pmfs_kernel(self.queue, (p, self.n), None, *VIEW.args(self.values),
                          self._points(points), buf)
        cl.enqueue_copy(self.queue, out, buf)
        return out
