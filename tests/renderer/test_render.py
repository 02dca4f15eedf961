"""End-to-end renders on PoCL: reproducibility, agreement between estimators, outputs."""

from pathlib import Path

import numpy as np

from manylights.renderer.accumulate import Accumulator
from manylights.analysis.stats import normal_sf, sidak_alpha, tile_z_test
from manylights.renderer.passes import Renderer
from manylights.renderer.loop import render
from manylights.scene.mitsuba_xml import load_scene

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"


def small(scene, width, height):
    """The same scene on a smaller film (same field of view)."""
    scene.sensor.width, scene.sensor.height = width, height
    return scene


def test_same_seed_same_image_bit_for_bit_whatever_the_pass_size():
    scene = small(load_scene(CORNELL), 48, 40)
    r = Renderer(scene, "uniform")
    a = render(scene, spp=12, seed=5, pass_size=12, renderer=r)
    b = render(scene, spp=12, seed=5, pass_size=5, renderer=r)
    c = render(scene, spp=12, seed=5, pass_size=1, renderer=r)
    for x in (b, c):
        assert np.array_equal(a.mean, x.mean) and np.array_equal(a.variance, x.variance)
        assert np.array_equal(a.samples, x.samples)
    d = render(scene, spp=12, seed=6, pass_size=12, renderer=r)
    assert not np.array_equal(a.mean, d.mean)


def test_device_sums_give_the_host_accumulation_bit_for_bit():
    """render_pass_sums adds samples on the device in sample order, as the host does."""
    scene = small(load_scene(CORNELL), 40, 30)
    for options in ("uniform", "contribution-cdf"):
        r = Renderer(scene, options)
        if r.sums_kernel is None:   # a device without doubles renders through the host
            continue
        host = render(scene, spp=7, seed=2, pass_size=7, renderer=r, device_sums=False)
        r.max_items = 64            # launches in chunks, as for contribution-cdf's scratch
        dev = render(scene, spp=7, seed=2, pass_size=3, renderer=r, device_sums=True)
        assert np.array_equal(host.mean, dev.mean) and np.array_equal(host.variance, dev.variance)
        assert np.array_equal(host.samples, dev.samples)
        assert host.metadata["shadow_rays"] == dev.metadata["shadow_rays"]
        # Resumed from a device render's accumulators: still the same image.
        part = render(scene, spp=4, seed=2, renderer=r, device_sums=True)
        rest = render(scene, spp=7, seed=2, renderer=r, accumulator=part.accumulator,
                      start_sample=4, device_sums=True)
        assert np.array_equal(host.mean, rest.mean) and np.array_equal(host.samples, rest.samples)
    assert Renderer(scene, "uniform").sums_kernel is not None, "PoCL has doubles"


def test_device_sums_leave_non_finite_samples_out_and_count_them():
    import dataclasses

    import pyopencl as cl

    from manylights.renderer.program import build
    scene = small(load_scene(CORNELL), 16, 12)
    r = Renderer(scene, "uniform")
    r.spec = dataclasses.replace(r.spec, defines=r.spec.defines + ("INJECT_NONFINITE_PIXEL=37",))
    r.program = build(r.ctx, r.spec)
    r.kernel = cl.Kernel(r.program, "render_pass")
    r.sums_kernel = cl.Kernel(r.program, "render_pass_sums")
    host = render(scene, spp=6, seed=1, pass_size=4, renderer=r, device_sums=False)
    dev = render(scene, spp=6, seed=1, pass_size=4, renderer=r, device_sums=True)
    for res in (host, dev):
        assert res.metadata["nonfinite_samples"] == 3
        assert res.samples.reshape(-1)[37] == 3 and np.isfinite(res.mean).all()
    assert np.array_equal(host.mean, dev.mean) and np.array_equal(host.samples, dev.samples)


def image_mean_z(a, b):
    """Z-score of the difference of two renders' whole-image means."""
    n = a.mean.shape[0] * a.mean.shape[1]
    va = a.variance.sum(axis=(0, 1)) / n**2
    vb = b.variance.sum(axis=(0, 1)) / n**2
    return (a.mean.mean(axis=(0, 1)) - b.mean.mean(axis=(0, 1))) / np.sqrt(va + vb)


def test_uniform_agrees_with_all_on_cornell_36():
    """Two unbiased estimators of the same image: per-tile Z-tests (Sidak-corrected) and a
    whole-image Z-test on the difference, with variances from the variance channels."""
    scene = small(load_scene(CORNELL), 128, 128)
    u = render(scene, "uniform", spp=64, seed=1)
    a = render(scene, "all", spp=8, seed=2)
    for x in (u, a):
        assert x.metadata["nonfinite_samples"] == 0
    res = tile_z_test(u.mean, u.variance, a.mean, a.variance, tile=8, alpha=0.01)
    assert res.passed, (res.failures, res.worst())
    z = image_mean_z(u, a)
    assert np.all(2 * normal_sf(np.abs(z)) > sidak_alpha(0.01, 3)), z


def test_the_agreement_test_detects_a_bias():
    """The same comparison fails when one estimator is biased by 10 % (about 7 standard
    errors of the image mean here): the test has power."""
    scene = small(load_scene(CORNELL), 128, 128)
    u = render(scene, "uniform", spp=64, seed=1)
    a = render(scene, "all", spp=8, seed=2)
    a.mean *= 1.10
    z = image_mean_z(u, a)
    assert np.any(2 * normal_sf(np.abs(z)) < sidak_alpha(0.01, 3)), z


def test_variance_channel_predicts_the_spread_across_seeds():
    """The variance of the pixel mean, estimated inside one render, matches the variance of
    independent renders' means (ratio within a chi-square bound at the tile level)."""
    scene = small(load_scene(CORNELL), 32, 32)
    r = Renderer(scene, "uniform")
    runs = [render(scene, spp=16, seed=100 + i, renderer=r) for i in range(24)]
    means = np.stack([x.mean for x in runs])
    across = means.var(axis=0, ddof=1).mean()
    within = np.stack([x.variance for x in runs]).mean()
    # 24 runs x 3072 values: the ratio's sampling error is a few percent.
    assert 0.85 < across / within < 1.15, across / within


def test_accumulator_counts_and_excludes_non_finite_samples():
    acc = Accumulator(3)
    s = np.array([[[1, 1, 1], [np.nan, 0, 0], [2, 2, 2]],
                  [[3, 3, 3], [1, 1, 1], [np.inf, 0, 0]]], np.float32)
    acc.add(s)
    assert acc.nonfinite == 2
    assert list(acc.count) == [2, 1, 1]
    np.testing.assert_allclose(acc.mean()[:, 0], [2, 1, 2])
    np.testing.assert_allclose(acc.variance_of_mean()[:, 0], [1.0, 0.0, 0.0])
    # 1e20-scale radiance: squares are float64 and neither overflow nor lose the variance.
    big = Accumulator(1)
    big.add(np.array([[[1e20] * 3], [[3e20] * 3]], np.float32))
    np.testing.assert_allclose(big.variance_of_mean()[0], 1e40, rtol=1e-6)


def test_a_pixel_list_changed_in_place_is_rendered_as_it_is_now():
    """Device copies of pixel lists are keyed by content: changing a list in place between
    passes renders the new pixels, not a stale copy."""
    scene = small(load_scene(CORNELL), 16, 16)
    r = Renderer(scene, "uniform")
    pixels = np.arange(0, 32, dtype=np.uint32)
    a = r.run_pass(3, 0, 2, pixels).samples
    pixels += 100
    b = r.run_pass(3, 0, 2, pixels).samples
    c = r.run_pass(3, 0, 2, np.arange(100, 132, dtype=np.uint32)).samples
    assert np.array_equal(b, c) and not np.array_equal(a, b)
