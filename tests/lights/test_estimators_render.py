"""Every estimator renders the same image as `all` (unbiased), under Sidak-corrected per-tile
Z-tests and a whole-image Z-test, with variances from the variance channels; on cornell-36
and on a generated 1,000-light scene. `path` with max_depth 2 is `direct`; MIS on and off
agree."""

from pathlib import Path

import numpy as np
import pytest

from manylights.analysis.stats import normal_sf, sidak_alpha, tile_z_test
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.renderer.loop import render
from manylights.scene.mitsuba_xml import load_scene

ROOT = Path(__file__).resolve().parents[2]
ALPHA = 0.01


def reduced(path, width, height):
    scene = load_scene(path)
    scene.sensor.width, scene.sensor.height = width, height
    return scene


def assert_same_expectation(a, b, tile=8):
    res = tile_z_test(a.mean, a.variance, b.mean, b.variance, tile=tile, alpha=ALPHA)
    assert res.passed, f"{res.failures}/{res.num_tests} tiles differ, worst |z| {res.worst():.2f}"
    n = a.mean.shape[0] * a.mean.shape[1]
    z = (a.mean.mean((0, 1)) - b.mean.mean((0, 1))) / np.sqrt(
        (a.variance.sum((0, 1)) + b.variance.sum((0, 1))) / n**2)
    assert np.all(2 * normal_sf(np.abs(z)) > sidak_alpha(ALPHA, 3)), z
    for r in (a, b):
        assert r.metadata["nonfinite_samples"] == 0


ESTIMATORS = [RenderOptions(estimator=e) for e in
              ("uniform", "power", "contribution", "contribution-cdf", "tree")]
ESTIMATORS += [RenderOptions(estimator="ris", ris_source="power", candidates=8),
               RenderOptions(estimator="ris", ris_source="tree", candidates=4)]
NAMES = [f"{o.estimator}-{o.ris_source}" if o.estimator == "ris" else o.estimator for o in ESTIMATORS]


def _setup(name, width, height, reference_spp):
    """A reduced scene on the device and its `all` reference (seed 1000)."""
    scene = reduced(ROOT / "scenes" / name, width, height)
    ds = DeviceScene(scene)
    ref = render(scene, spp=reference_spp, seed=1000,
                 renderer=Renderer(scene, RenderOptions("all"), device_scene=ds))
    return scene, ds, ref


@pytest.fixture(scope="module")
def cornell():
    return _setup("cornell-36.xml", 64, 64, 32)


@pytest.fixture(scope="module")
def many():
    # 32 spp: every estimator is compared with this one reference, so its own fluctuation
    # moves all their whole-image z-scores together (at 8 spp it put them all at +1.5..+3).
    return _setup("many-1000.xml", 48, 36, 32)


def _render(setup, options, spp, seed):
    scene, ds, _ = setup
    return render(scene, spp=spp, seed=seed, renderer=Renderer(scene, options, device_scene=ds))


@pytest.mark.parametrize("options", ESTIMATORS, ids=NAMES)
def test_agrees_with_all_on_cornell_36(cornell, options):
    assert_same_expectation(_render(cornell, options, 64, 7), cornell[2])


@pytest.mark.slow
@pytest.mark.parametrize("options", ESTIMATORS, ids=NAMES)
def test_agrees_with_all_on_1000_lights(many, options):
    spp = 16 if options.estimator.startswith("contribution") else 64
    assert_same_expectation(_render(many, options, spp, 7), many[2], tile=6)


@pytest.mark.parametrize("estimator", ["power", "tree"])
def test_path_with_max_depth_2_is_direct(cornell, estimator):
    for mis in (True, False):
        d = _render(cornell, RenderOptions(estimator=estimator, mis=mis), 64, 11)
        p = _render(cornell, RenderOptions(estimator=estimator, mis=mis, integrator="path",
                                           max_depth=2), 64, 12)
        assert_same_expectation(d, p)


def test_mis_on_and_off_agree(cornell):
    on = _render(cornell, RenderOptions(estimator="power", mis=True), 64, 21)
    off = _render(cornell, RenderOptions(estimator="power", mis=False), 64, 22)
    assert on.metadata["mis"] and not off.metadata["mis"]
    assert_same_expectation(on, off)


def test_deeper_paths_add_light():
    """Indirect light is positive: max_depth 3 is brighter than 2 by many standard errors
    (emitters hidden from the camera, whose pixel-footprint noise would drown it)."""
    scene = reduced(ROOT / "scenes" / "cornell-36.xml", 48, 48)
    scene.hide_emitters = True
    ds = DeviceScene(scene)
    runs = [render(scene, spp=32, seed=31 + d, renderer=Renderer(
        scene, RenderOptions(estimator="power", integrator="path", max_depth=d),
        device_scene=ds)) for d in (2, 3)]
    n = 48 * 48
    lum = np.array([0.2126, 0.7152, 0.0722])
    diff = (runs[1].mean.mean((0, 1)) - runs[0].mean.mean((0, 1))) @ lum
    se = np.sqrt((runs[0].variance.sum((0, 1)) + runs[1].variance.sum((0, 1))) @ lum**2) / n
    assert diff > 5 * se, (diff, se)
