"""Every estimator renders the same image as `all` (unbiased), on cornell-36 and on a
generated 1,000-light scene, under per-tile Z-tests and a whole-image Z-test per channel
(image_agreement.py: one family at level 0.01, tile variances pooled over neighbouring tiles,
as heavy-tailed samples make a tile's own variance estimate too small exactly where its mean
is). `path` with max_depth 2 is `direct`; MIS on and off agree.

Emitters are hidden from the camera: a pixel that sees part of a light is estimator-
independent noise (cornell-36 at 64 spp: 1.4 % relative standard error of the whole image,
`all` and `uniform` alike), which buried biases of a few percent. Each estimator gets the
samples that bring the whole image's relative standard error (with the reference's) under a
bound the test asserts, so it keeps the power it states:

- cornell-36, 64 x 64: under 0.22 %, so a 1 % bias of the image is detected with probability
  0.9 (whole-image critical |z| 3.14, plus 1.28 for the power);
- many-1000, 48 x 36: under 0.65 %, so a 3 % bias is.

The tile test is for local errors: the median tile's relative standard error is stated
with each scene's spp table, and with it the local bias a tile detects with probability 0.9."""

from pathlib import Path

import numpy as np
import pytest

from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import DeviceScene, Renderer
from manylights.renderer.loop import render
from manylights.scene.mitsuba_xml import load_scene

from image_agreement import compare

ROOT = Path(__file__).resolve().parents[2]
ALPHA = 0.01


def reduced(path, width, height):
    scene = load_scene(path)
    scene.sensor.width, scene.sensor.height = width, height
    return scene


def assert_same_expectation(a, b, tile=8, max_rel_se=None):
    """a and b (render results) have the same expectation; with max_rel_se, the comparison
    also has the power it claims: the whole image's relative standard error is below it."""
    res = compare(a.mean, a.variance, b.mean, b.variance, tile=tile, alpha=ALPHA)
    assert res.passed, str(res)
    if max_rel_se is not None:
        assert res.rel_se.max() <= max_rel_se, str(res)
    for r in (a, b):
        assert r.metadata["nonfinite_samples"] == 0
    return res


ESTIMATORS = [RenderOptions(estimator=e) for e in
              ("uniform", "power", "contribution", "contribution-cdf", "tree")]
ESTIMATORS += [RenderOptions(estimator="ris", ris_source="power", candidates=8),
               RenderOptions(estimator="ris", ris_source="tree", candidates=4)]
NAMES = [f"{o.estimator}-{o.ris_source}" if o.estimator == "ris" else o.estimator for o in ESTIMATORS]

# Samples per pixel for a whole-image relative standard error under the bound, the
# reference's included. Measured at seed 7: cornell-36 0.12 to 0.18 % (a 0.5 to 0.8 % bias
# is detected with probability 0.9); median 8 x 8 tile 1.3 to 1.6 % (critical |z| 4.21: a
# local bias of 7 to 9 %).
CORNELL_SPP = {"uniform": 1024, "power": 512, "contribution": 32, "contribution-cdf": 32,
               "tree": 128, "ris-power": 128, "ris-tree": 64}
CORNELL_MAX_REL_SE = 0.0022
# many-1000: 0.25 to 0.49 % (a 1.1 to 2.2 % bias); median 6 x 6 tile 1.5 to 3.4 % (critical
# |z| 4.14: a local bias of 8 to 18 %).
MANY_SPP = {"uniform": 2048, "power": 512, "contribution": 16, "contribution-cdf": 16,
            "tree": 64, "ris-power": 128, "ris-tree": 128}
MANY_MAX_REL_SE = 0.0065


def _setup(name, width, height, reference_spp):
    """A reduced scene, emitters hidden, on the device, and its `all` reference (seed 1000)."""
    scene = reduced(ROOT / "scenes" / name, width, height)
    scene.hide_emitters = True
    ds = DeviceScene(scene)
    ref = render(scene, spp=reference_spp, seed=1000,
                 renderer=Renderer(scene, RenderOptions("all"), device_scene=ds))
    return scene, ds, ref


@pytest.fixture(scope="module")
def cornell():
    return _setup("cornell-36.xml", 64, 64, 64)     # relative standard error 0.05 %


@pytest.fixture(scope="module")
def many():
    # Every estimator is compared with this one reference, so its own fluctuation moves all
    # their whole-image z-scores together: 32 spp of `all` gives 0.12 %.
    return _setup("many-1000.xml", 48, 36, 32)


def _render(setup, options, spp, seed):
    scene, ds, _ = setup
    return render(scene, spp=spp, seed=seed, renderer=Renderer(scene, options, device_scene=ds))


@pytest.mark.parametrize("options", ESTIMATORS, ids=NAMES)
def test_agrees_with_all_on_cornell_36(cornell, options):
    name = NAMES[ESTIMATORS.index(options)]
    assert_same_expectation(_render(cornell, options, CORNELL_SPP[name], 7), cornell[2],
                            max_rel_se=CORNELL_MAX_REL_SE)


@pytest.mark.slow
@pytest.mark.parametrize("options", ESTIMATORS, ids=NAMES)
def test_agrees_with_all_on_1000_lights(many, options):
    """`uniform` among 1000 lights of four decades of power is the heavy-tailed case: with
    each tile's own variance, 13 of 40 correct 64-spp renders failed some tile (|z| 4 to 7);
    with the pooled variance none of 40 did, nor any of 10 seeds at the spp below for any
    estimator. A 3 % bias of the pmf (every pmf x 1.03 in select_one.cl) failed 8 of 8 seeds
    for uniform and power (whole-image z -4.2 to -6.8). Power: see MANY_SPP."""
    name = NAMES[ESTIMATORS.index(options)]
    assert_same_expectation(_render(many, options, MANY_SPP[name], 7), many[2], tile=6,
                            max_rel_se=MANY_MAX_REL_SE)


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
