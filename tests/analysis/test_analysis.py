"""manylights.analysis: metrics on hand-computed values, time to target on a power law, the
variance-of-mean estimate against the across-runs variance, false colour and plots."""

import math
from pathlib import Path

import numpy as np
import pytest

from manylights.analysis import compare, metrics, plots, raster, variance

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"


# ------------------------------------------------------------------------------- metrics

X = np.array([[1.0, 2.0, 0.0], [4.0, 0.5, 0.2]])
REF = np.array([[1.0, 1.0, 0.5], [2.0, 0.5, 0.0]])


def test_relmse_mse_mare_hand_computed():
    # Per value: (x - ref)^2 = 0, 1, 0.25, 4, 0, 0.04; ref^2 + 0.01 = 1.01, 1.01, 0.26,
    # 4.01, 0.26, 0.01; |ref| + 0.01 = 1.01, 1.01, 0.51, 2.01, 0.51, 0.01.
    rel = (0 + 1 / 1.01 + 0.25 / 0.26 + 4 / 4.01 + 0 + 0.04 / 0.01) / 6
    assert metrics.relmse(X, REF) == pytest.approx(rel, rel=1e-12)
    assert metrics.mse(X, REF) == pytest.approx((0 + 1 + 0.25 + 4 + 0 + 0.04) / 6, rel=1e-12)
    mare = (0 + 1 / 1.01 + 0.5 / 0.51 + 2 / 2.01 + 0 + 0.2 / 0.01) / 6
    assert metrics.mare(X, REF) == pytest.approx(mare, rel=1e-12)
    assert metrics.relmse(REF, REF) == 0.0 and metrics.mare(REF, REF) == 0.0
    # eps is a parameter; relMSE is symmetric in the error's sign.
    assert metrics.relmse(X, REF, eps=1.0) == pytest.approx(
        (0 + 1 / 2 + 0.25 / 1.25 + 4 / 5 + 0 + 0.04 / 1) / 6)
    assert metrics.relmse(2 * REF - X, REF) == pytest.approx(metrics.relmse(X, REF))


def test_metrics_average_over_pixels_and_channels():
    x = np.zeros((2, 3, 3))
    ref = np.zeros((2, 3, 3))
    x[0, 0, 1] = 0.1  # one value of 18 off by 0.1
    assert metrics.relmse(x, ref) == pytest.approx(0.01 / 0.01 / 18)
    assert metrics.relmse_map(x, ref)[0, 0] == pytest.approx(1.0 / 3)
    with pytest.raises(ValueError):
        metrics.relmse(x, ref[:1])


def test_efficiency_and_expected_relmse():
    assert metrics.efficiency(0.5, 4.0) == pytest.approx(0.5)
    assert metrics.efficiency(0.0, 1.0) is None and metrics.efficiency(0.1, 0.0) is None
    var = np.full((2, 2, 3), 0.02)
    ref = np.ones((2, 2, 3))
    assert metrics.expected_relmse(var, ref) == pytest.approx(0.02 / 1.01)


@pytest.mark.parametrize("c, a, target", [(0.2, 1.0, 0.03), (0.1, 0.5, 0.04), (3.0, 1.7, 0.2)])
def test_time_to_target_is_exact_on_a_power_law(c, a, target):
    t = np.array([0.5, 1.0, 2.0, 4.0, 8.0, 16.0])
    e = c * t ** -a
    exact = (c / target) ** (1.0 / a)
    assert t[0] < exact < t[-1]
    got = metrics.time_to_target_detail(t, e, target)
    assert got.how == "interpolated"
    assert got.seconds == pytest.approx(exact, rel=1e-12)
    # Order of the points does not matter.
    perm = [3, 0, 5, 1, 4, 2]
    assert metrics.time_to_target(t[perm], e[perm], target) == pytest.approx(exact, rel=1e-12)


def test_time_to_target_never_extrapolates():
    t = [1.0, 2.0, 4.0]
    e = [0.4, 0.2, 0.1]
    assert metrics.time_to_target(t, e, 0.05) is None
    assert metrics.time_to_target_detail(t, e, 0.05).how == "not-reached"
    first = metrics.time_to_target_detail(t, e, 0.5)
    assert first.how == "first-point" and first.seconds == 1.0  # an upper bound only
    assert metrics.time_to_target(t, e, 0.2) == pytest.approx(2.0)
    # A noisy curve: the first crossing counts.
    assert metrics.time_to_target([1, 2, 4, 8], [0.4, 0.09, 0.2, 0.05], 0.1) == pytest.approx(
        math.exp(math.log(1) + (math.log(0.1) - math.log(0.4)) /
                 (math.log(0.09) - math.log(0.4)) * math.log(2)))


# ------------------------------------------------------------------------------ variance

def test_relative_and_across_runs_variance_hand_computed():
    mean = np.array([0.0, 1.0, 2.0])
    var = np.array([0.01, 0.5, 4.01])
    assert np.allclose(variance.relative_variance(mean, var), [1.0, 0.5 / 1.01, 1.0])
    runs = np.array([[1.0, 0.0], [3.0, 0.0], [2.0, 0.0]])  # R = 3 runs of 2 values
    assert np.allclose(variance.across_runs_variance(runs), [1.0, 0.0])  # ddof = 1
    with pytest.raises(ValueError):
        variance.across_runs_variance(runs[:1])
    r, bad = variance.variance_ratio(np.array([2.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    assert np.allclose(r, [2.0, 1.0, 0.0]) and bad == 1


def test_ratio_check_bound_on_synthetic_gaussian_runs():
    """Gaussian samples with known variance: the ratio check's mean is within its bound."""
    rng = np.random.default_rng(5)
    runs, spp, pixels = 16, 8, 2000
    sigma = rng.uniform(0.1, 3.0, size=(pixels, 3))
    samples = rng.normal(1.0, 1.0, size=(runs, spp, pixels, 3)) * sigma
    means = samples.mean(axis=1)
    est = (samples.var(axis=1, ddof=1) / spp).mean(axis=0)
    c = variance.ratio_check(variance.across_runs_variance(means), est, runs, spp)
    assert c["ratio_within_bound"], c
    assert abs(c["ratio_mean"] - 1.0) < 0.05


@pytest.fixture(scope="module")
def small_cornell():
    from manylights.scene.mitsuba_xml import load_scene
    scene = load_scene(CORNELL)
    scene.sensor.width = scene.sensor.height = 32
    return scene


@pytest.mark.parametrize("estimator", ["uniform", "power"])
def test_variance_of_mean_agrees_with_across_runs_variance(small_cornell, estimator):
    """R = 16 renders of 16 spp: each pixel's across-runs sample variance is sigma^2/n times
    chi2(15)/15 (mean 1, sd 0.37), so over ~1000 pixels the mean ratio to the estimate has
    sd ~0.012; the estimate's own noise adds an upward bias of a few percent. +-15 % is far
    outside both, and the library's stated bound must hold too."""
    from manylights.renderer.options import RenderOptions
    study = variance.render_variance_study(small_cornell, RenderOptions(estimator=estimator),
                                           spp=16, runs=16, seed=100)
    s = study["summary"]
    assert study["across"].shape == (32, 32, 3) and study["ratio"].shape == (32, 32, 3)
    assert s["ratio_pixels"] > 500
    assert abs(s["ratio_mean"] - 1.0) < 0.15, s
    assert s["ratio_within_bound"], s
    assert s["ratio_inconsistent_values"] == 0
    assert np.all(np.isfinite(study["ratio"])) and np.all(study["relvar"] >= 0)
    assert s["expected_relmse"] == pytest.approx(study["relvar"].mean())


# ---------------------------------------------------------------------- false colour, plots

def _luminance(rgb):
    rgb = np.asarray(rgb, np.float64)
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def test_viridis_control_points_and_monotone_lightness():
    assert np.allclose(plots.viridis(0.0), (0.267004, 0.004874, 0.329415))
    assert np.allclose(plots.viridis(0.5), (0.127568, 0.566949, 0.550556))
    assert np.allclose(plots.viridis(1.0), (0.993248, 0.906157, 0.143936))
    lum = _luminance(plots.viridis(np.linspace(0, 1, 1001)))
    assert np.all(np.diff(lum) > 0)
    assert np.allclose(plots.viridis([-1.0, 2.0]), plots.viridis([0.0, 1.0]))
    assert np.allclose(plots.viridis(np.nan), plots.NAN_COLOUR)


def test_false_colour_is_monotone_along_viridis_with_a_colour_bar():
    w = 64
    values = np.tile(np.logspace(-4, 0, w), (48, 1))  # rising to the right over 4 decades
    img = plots.false_colour(values, 1e-4, 1.0, log=True, scale=1)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    pad, top = 8, 8
    row = img[top + 10, pad:pad + w]
    lum = _luminance(row)
    assert np.all(np.diff(lum) >= 0) and lum[-1] > lum[0] + 100
    assert np.allclose(row[0] / 255, plots.viridis(0.0), atol=1 / 255)
    assert np.allclose(row[-1] / 255, plots.viridis(1.0), atol=1 / 255)
    # The colour bar: right of the image, viridis from yellow (top) to purple (bottom).
    bx = pad + w + pad
    bar = img[top:top + 60, bx + 7]
    assert np.allclose(bar[0] / 255, plots.viridis(1.0), atol=0.03)
    assert np.allclose(bar[-1] / 255, plots.viridis(0.0), atol=0.03)
    assert np.all(np.diff(_luminance(bar)) <= 0)
    # The scale's numbers: dark ink right of the bar, on a white background.
    labels = img[:, bx + 14 + 4:]
    assert (labels.max(axis=2) < 80).sum() > 50
    # Values past the range are clipped, zeros on a log scale go to the bottom colour.
    img2 = plots.false_colour(np.array([[0.0, 1e-9, 1e3]]), 1e-4, 1.0, scale=1)
    assert np.allclose(img2[8, 8] / 255, plots.viridis(0.0), atol=1 / 255)
    assert np.allclose(img2[8, 10] / 255, plots.viridis(1.0), atol=1 / 255)


def test_ticks_and_number_format():
    assert plots.format_number(1e-5) == "1e-5" and plots.format_number(0.001) == "0.001"
    assert plots.format_number(2500.0) == "2.5e3" and plots.format_number(1.0) == "1"
    major, minor = plots.log_ticks(1e-3, 1.0)
    assert major == pytest.approx([1e-3, 1e-2, 1e-1, 1.0]) and 2e-3 in minor
    major, _ = plots.log_ticks(0.15, 0.9)  # no decade inside: 2x and 5x are labelled
    assert major == pytest.approx([0.2, 0.5])
    v = np.concatenate([np.full(10, 3e-5), np.full(1000, 0.01), np.full(10, 0.2), [0.0, np.nan]])
    assert plots.auto_range(v) == (1e-5, 1.0)  # percentiles widened to whole decades


def test_font_draws_every_character_it_knows():
    for ch, g in raster.GLYPHS.items():
        assert g.shape == (raster.GLYPH_H, raster.GLYPH_W)
        assert g.any() or ch == " ", ch
    m = raster.text_mask("relMSE 1e-3", scale=2)
    assert m.shape == (2 * raster.GLYPH_H, 2 * (11 * raster.ADVANCE_X - 1)) and m.any()


def test_loglog_plot_and_montage():
    curves = [("uniform", [0.1, 0.2, 0.4], [0.4, 0.2, 0.1]),
              ("power", [0.1, 0.2, 0.4], [0.2, 0.1, 0.05])]
    img = plots.loglog_plot(curves, "wall seconds", "relMSE", title="t", hline=(0.1, "target"))
    assert img.shape == (600, 900, 3) and img.dtype == np.uint8
    for colour in plots.PALETTE[:2]:  # both curves are drawn in their colours
        c = np.round(colour * 255).astype(int)
        assert (np.abs(img.astype(int) - c).max(axis=2) < 4).sum() > 100
    a = np.zeros((10, 12, 3), np.uint8)
    m = plots.montage([(a, ["one", "x"]), (a + 255, ["two"])])
    assert m.shape[0] > 10 and m.shape[1] >= 2 * 12


# ------------------------------------------------------------------------- compare helpers

def test_summarise_ranks_by_time_to_target():
    rows = []
    for name, c in (("slow", 1.0), ("fast", 0.25), ("never", 50.0)):
        for t in (1.0, 2.0, 4.0):
            rel = c * 0.1 / t
            rows.append({"estimator": name, "budget": t, "spp": int(t * 10), "relmse": rel,
                         "wall_seconds": t, "kernel_seconds": t / 2,
                         "efficiency": metrics.efficiency(rel, t)})
    s = compare.summarise(rows, 0.05)
    assert [x["estimator"] for x in s] == ["fast", "slow", "never"]
    assert s[0]["time_to_target_how"] == "first-point" and s[0]["time_to_target"] == 1.0
    assert s[1]["time_to_target"] == pytest.approx(2.0)
    assert s[1]["kernel_time_to_target"] == pytest.approx(1.0)
    assert s[2]["time_to_target"] is None and s[2]["rank"] == 3
    t, pick = compare.equal_time_rows(rows)
    assert t == 4.0 and pick["fast"]["budget"] == 4.0


def test_crop_window_finds_the_error():
    ref = np.ones((40, 60, 3))
    img = ref.copy()
    img[20:30, 44:54] += 1.0
    x, y, w, h = compare.crop_window([img], ref, 12)
    assert (w, h) == (12, 12)
    assert x <= 44 and x + w >= 54 - 3 and y <= 20 + 3 and y + h >= 30 - 3


def test_time_budgets_render_until_spent(small_cornell):
    from manylights.renderer.loop import render
    ref_res = render(small_cornell, "all", spp=4, seed=999)
    ref = compare.Reference(ref_res.mean, ref_res.variance, "test", None, "rendered")
    rows = compare.run_comparison(small_cornell, ["uniform"], [0.02, 0.06], ref,
                                  time_budget=True, seed=7)
    assert [r["budget"] for r in rows] == [0.02, 0.06]
    assert [r["seed"] for r in rows] == [7, 8]
    for r in rows:
        assert r["wall_seconds"] >= r["budget"] and r["spp"] >= 1
        assert r["budget_kind"] == "seconds" and r["efficiency"] > 0
    assert rows[1]["spp"] > rows[0]["spp"]


def test_measure_reports_how_concentrated_the_error_is():
    ref = compare.Reference(np.ones((40, 50, 3)), None, "ones", None, "rendered")
    img = ref.image + 0.01
    spread = compare.measure(img, ref)
    assert spread["relmse"] == pytest.approx(1e-4 / 1.01)
    assert spread["relmse_top_share"] == pytest.approx(2 / 2000)  # 2 of 2000 pixels
    img[7, 9] = 100.0
    spiky = compare.measure(img, ref)
    assert spiky["relmse_top_share"] > 0.99
