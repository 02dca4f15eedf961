"""manylights.analysis: metrics on hand-computed values, time to target on a power law, the
variance-of-mean estimate against the across-runs variance, the comparison's tables with
intervals, variants, FLIP, and the matplotlib figures."""

import math
from pathlib import Path

import numpy as np
import pytest

from manylights.analysis import compare, flip, metrics, plots, summary, variance, variants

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


# ------------------------------------------------------------------------------- figures

def test_number_format_and_display_range():
    assert plots.format_number(1e-5) == "1e-5" and plots.format_number(0.001) == "0.001"
    assert plots.format_number(2500.0) == "2.5e3" and plots.format_number(1.0) == "1"
    v = np.concatenate([np.full(10, 3e-5), np.full(1000, 0.01), np.full(10, 0.2), [0.0, np.nan]])
    assert plots.auto_range(v) == (1e-5, 1.0)  # percentiles widened to whole decades


def _points(spread=True):
    pts = []
    for name, c in (("uniform", 1.0), ("power", 0.3)):
        for b, t in ((1, 0.1), (2, 0.2), (4, 0.4)):
            m = c * 0.1 / t
            pts.append({"estimator": name, "budget": b, "runs": 4 if spread else 1,
                        "relmse": m, "relmse_lo": 0.0 if (spread and b == 1) else
                        (0.8 * m if spread else None), "relmse_hi": 1.2 * m if spread else None,
                        "wall_seconds": t, "kernel_seconds": t / 2})
    return pts


def test_error_vs_time_draws_bands_the_target_and_labels_its_axis():
    from matplotlib.collections import PolyCollection
    fig = plots.error_vs_time(_points(), "kernel_seconds", 0.05, "title",
                              {"uniform": -1.0, "power": -0.98})
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    assert "kernel seconds" in ax.get_xlabel() and "95 %" in ax.get_ylabel()
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 2  # one interval band per estimator
    # A band's lower edge cut at 0 is drawn at the foot of the axes, never lost off a log one.
    assert all(np.isfinite(b.get_paths()[0].vertices).all() for b in bands)
    assert np.all(bands[0].get_paths()[0].vertices[:, 1] >= ax.get_ylim()[0] * (1 - 1e-9))
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["uniform (slope -1.00)", "power (slope -0.98)", "target 0.05"]
    line = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert line and line[0].get_ydata()[0] == 0.05
    fig = plots.error_vs_time(_points(spread=False), "wall_seconds")
    assert not [c for c in fig.axes[0].collections if isinstance(c, PolyCollection)]
    assert "wall seconds" in fig.axes[0].get_xlabel() and "warm" in fig.axes[0].get_xlabel()


def test_maps_share_one_scale_and_colour_bar(tmp_path):
    a = np.logspace(-4, 0, 64).reshape(8, 8)
    b = a * 100.0  # past the top of the scale
    fig = plots.maps([("a", a), ("b", b)], 1e-4, 1.0, True, "t", "relvar")
    images = [im for ax in fig.axes for im in ax.get_images()]
    assert len(images) == 2
    assert {(im.norm.vmin, im.norm.vmax) for im in images} == {(1e-4, 1.0)}
    assert images[0].norm is images[1].norm or images[0].norm == images[1].norm
    bars = [ax for ax in fig.axes if ax.get_ylabel() == "relvar"]
    assert len(bars) == 1  # one colour bar for every panel
    assert images[0].get_cmap().name.startswith("viridis")
    # Values past the scale take its end colour; the data are not changed.
    assert np.asarray(images[1].get_array()).max() == 1.0 and b.max() == 100.0
    names = plots.save(fig, tmp_path / "maps", metadata={"manylights:shows": "x"})
    assert names == ["maps.png", "maps.pdf"]
    import OpenImageIO as oiio
    png = oiio.ImageInput.open(str(tmp_path / "maps.png"))
    assert png.spec().get_string_attribute("manylights:shows") == "x"
    assert (tmp_path / "maps.pdf").read_bytes()[:5] == b"%PDF-"
    with pytest.raises(ValueError):
        plots.maps([], 0.1, 1.0)


def test_crops_show_the_pixels_as_given():
    img = np.zeros((6, 4, 3), np.uint8)
    img[2, 1] = (255, 0, 0)
    fig = plots.crops([("one\ntwo", img), ("ref", img)], "t")
    ims = [ax.get_images()[0] for ax in fig.axes if ax.get_images()]
    assert len(ims) == 2 and np.array_equal(ims[0].get_array(), img)
    assert fig.axes[0].get_title() == "one\ntwo"


# ---------------------------------------------------------------------------------- FLIP

def test_flip_is_zero_for_equal_images_and_grows_with_the_difference():
    rng = np.random.default_rng(2)
    ref = rng.uniform(0.05, 0.8, size=(24, 32, 3))
    m, mean = flip.flip_map(ref, ref)
    assert m.shape == (24, 32) and mean == 0.0 and np.all(m == 0)
    small = flip.flip_map(ref * 1.05, ref)[1]
    large = flip.flip_map(ref * 1.5, ref)[1]
    assert 0 < small < large <= 1
    assert flip.flip_map(ref * 1.5, ref)[0].mean() == pytest.approx(large, rel=1e-5)
    # Tone-mapped first: values past white look alike, so their FLIP is 0.
    assert flip.flip_map(ref + 10.0, ref + 20.0)[1] == 0.0
    assert flip.tone_map(np.array([0.0, 1.0, 5.0])).tolist() == [0.0, 1.0, 1.0]
    # Exposure scales before the tone map: one stop down of 2x is the image itself.
    assert flip.flip_map(2 * ref, ref, exposure=0.0)[1] > 0
    assert np.allclose(flip.tone_map(2 * ref, -1.0), flip.tone_map(ref))


# ------------------------------------------------------------------------------ variants

def test_variants_parse_as_written():
    from manylights.errors import ManylightsError
    from manylights.renderer.options import RenderOptions
    base = RenderOptions(candidates=8, shadow_rays=2)
    vs = variants.parse_variants("tree, ris:candidates=4,ris:candidates=16:source=tree,tree",
                                 base)
    assert [v.label for v in vs] == ["tree", "ris:candidates=4", "ris:candidates=16:source=tree"]
    assert vs[0].options == base.with_(estimator="tree")
    assert vs[1].options == base.with_(estimator="ris", candidates=4)
    assert vs[2].options == base.with_(estimator="ris", candidates=16, ris_source="tree")
    assert vs[1].options.shadow_rays == 2  # the shared options stay
    assert variants.parse_variant("power:mis=off:shadow-rays=3", base).options == base.with_(
        estimator="power", mis=False, shadow_rays=3)
    for bad in ("nosuch", "ris:candidates", "ris:colour=red", "ris:candidates=x",
                "ris:source=nowhere", "ris:candidates=4:candidates=5", ":candidates=4"):
        with pytest.raises(ManylightsError):
            variants.parse_variant(bad, base)
    with pytest.raises(ManylightsError):
        variants.parse_variants(" , ", base)


# ------------------------------------------------------------------------- compare tables

def _rows(curves, runs=4, seed=0):
    """Synthetic renders: relMSE = c / t times a run's noise factor, time t per budget."""
    rng = np.random.default_rng(seed)
    rows = []
    for name, c in curves:
        for b, t in ((1, 1.0), (2, 2.0), (4, 4.0)):
            for run in range(runs):
                rel = c * 0.1 / t * rng.uniform(0.9, 1.1)
                wall = t * rng.uniform(0.95, 1.05)
                rows.append({"estimator": name, "budget": b, "budget_kind": "spp",
                             "run": run, "spp": b, "relmse": rel, "mse": rel, "mare": rel,
                             "flip": 0.1 / t, "wall_seconds": wall, "kernel_seconds": wall / 2,
                             "relmse_top_share": 0.01})
    return rows


def test_points_are_means_over_runs_with_t_intervals():
    rows = _rows([("a", 1.0)])
    pts = summary.points(rows)
    assert [p["budget"] for p in pts] == [1, 2, 4] and all(p["runs"] == 4 for p in pts)
    rs = [r["relmse"] for r in rows if r["budget"] == 2]
    p = pts[1]
    half = 3.182446305284263 * np.std(rs, ddof=1) / 2.0
    assert p["relmse"] == pytest.approx(np.mean(rs))
    assert p["relmse_hi"] == pytest.approx(np.mean(rs) + half)
    assert p["relmse_lo"] == pytest.approx(np.mean(rs) - half)
    assert p["flip"] == pytest.approx(0.05) and p["flip_lo"] <= 0.05 <= p["flip_hi"]
    assert p["efficiency"] == pytest.approx(1 / (p["relmse"] * p["wall_seconds"]))


def test_summarise_ranks_by_time_to_target_with_intervals():
    rows = _rows([("slow", 1.0), ("fast", 0.25), ("never", 50.0)])
    s = summary.summarise(rows, 0.05, {"fast": {"setup_seconds": 2.0, "compile_seconds": 1.5,
                                                "warmup_seconds": 0.5}})
    assert [x["estimator"] for x in s] == ["fast", "slow", "never"]
    assert [x["rank"] for x in s] == [1, 2, 3]
    fast, slow, never = s
    assert fast["time_to_target_how"] == "first-point"
    assert slow["time_to_target"] == pytest.approx(2.0, rel=0.1)
    assert slow["time_to_target_lo"] <= slow["time_to_target"] <= slow["time_to_target_hi"]
    assert slow["kernel_time_to_target"] == pytest.approx(slow["time_to_target"] / 2, rel=0.1)
    assert never["time_to_target"] is None and never["time_to_target_hi"] is None
    for x in s:  # relMSE = c / t: slope -1 on both clocks
        assert x["slope"] == pytest.approx(-1.0, abs=0.15)
        assert x["slope_lo"] < x["slope"] < x["slope_hi"]
        assert x["kernel_slope"] == pytest.approx(x["slope"])
    assert fast["setup_seconds"] == 2.0 and slow["setup_seconds"] is None
    t, pick = summary.equal_time(summary.points(rows))
    assert t == pytest.approx(4.0, rel=0.06) and pick["fast"]["budget"] == 4
    with pytest.raises(ValueError):
        summary.summarise(rows, 0.0)


def test_time_to_target_interval_comes_from_the_band_edges():
    """The band's lower edge reaches the target first (earliest time), its upper edge last;
    an edge cut at 0 gives the segment's start, not its end."""
    pts = [{"estimator": "a", "budget": b, "runs": 4, "relmse": m, "relmse_lo": lo,
            "relmse_hi": hi, "wall_seconds": t, "kernel_seconds": t}
           for b, t, m, lo, hi in ((1, 1.0, 0.4, 0.3, 0.5), (2, 2.0, 0.2, 0.15, 0.25),
                                   (4, 4.0, 0.1, 0.0, 0.2))]
    got = summary._ttt(pts, "wall_seconds", 0.22, "t")
    assert got["t_lo"] < got["t"] < got["t_hi"]
    assert got["t"] == pytest.approx(metrics.time_to_target([1, 2, 4], [0.4, 0.2, 0.1], 0.22))
    assert got["t_lo"] == pytest.approx(metrics.time_to_target([1, 2], [0.3, 0.15], 0.22))
    assert got["t_hi"] == pytest.approx(metrics.time_to_target([2, 4], [0.25, 0.2], 0.22))
    assert 2.0 < got["t_hi"] < 4.0
    assert summary._ttt(pts, "wall_seconds", 0.16, "t")["t_hi_how"] == "not-reached"
    cut = summary._ttt(pts, "wall_seconds", 0.12, "t")
    assert cut["t_lo"] == 2.0 and cut["t"] > 2.0  # the lower edge is 0 at 4 s


def test_crop_window_finds_the_error():
    ref = np.ones((40, 60, 3))
    img = ref.copy()
    img[20:30, 44:54] += 1.0
    x, y, w, h = summary.crop_window([img], ref, 12)
    assert (w, h) == (12, 12)
    assert x <= 44 and x + w >= 54 - 3 and y <= 20 + 3 and y + h >= 30 - 3


def test_comparison_runs_seeds_and_time_budgets(small_cornell):
    from manylights.renderer.loop import render
    ref_res = render(small_cornell, "all", spp=4, seed=999)
    ref = compare.Reference(ref_res.mean, ref_res.variance, "test", None, "rendered")
    comp = compare.run_comparison(small_cornell, ["uniform"], [0.02, 0.06], ref,
                                  time_budget=True, seed=7, runs=2, flip=False)
    rows = comp.rows
    assert [(r["budget"], r["run"]) for r in rows] == [(0.02, 0), (0.06, 0), (0.02, 1),
                                                       (0.06, 1)]
    assert [r["seed"] for r in rows] == [7, 9, 8, 10]  # by budget, then run
    for r in rows:
        assert r["wall_seconds"] >= r["budget"] and r["spp"] >= 1 and r["flip"] is None
        assert r["budget_kind"] == "seconds" and r["efficiency"] > 0
    assert rows[1]["spp"] > rows[0]["spp"]
    s = comp.setup["uniform"]
    assert s["warmup_seconds"] > 0 and s["pass_size"] >= 1
    # The across-runs variance of each budget, from the runs' means.
    across = comp.across_runs_variance("uniform", 0.06)
    assert across.shape == (32, 32, 3) and np.all(across >= 0) and across.max() > 0


def test_comparison_images_are_those_of_plain_renders(small_cornell):
    """Warm-up, turns and variants change no image: each render is render() of its seed."""
    from manylights.renderer.loop import render
    ref = compare.Reference(np.full((32, 32, 3), 0.2), None, "flat", None, "rendered")
    comp = compare.run_comparison(small_cornell, ["power", "ris:candidates=2"], [2], ref,
                                  runs=2, seed=40, flip=False)
    seeds = {(r["estimator"], r["run"]): r["seed"] for r in comp.rows}
    assert seeds == {("power", 0): 40, ("power", 1): 41, ("ris:candidates=2", 0): 42,
                     ("ris:candidates=2", 1): 43}
    from manylights.renderer.options import RenderOptions
    plain = render(small_cornell, RenderOptions(estimator="ris", candidates=2), spp=2, seed=42)
    assert np.array_equal(comp.images[("ris:candidates=2", 2)][0], plain.mean)
    with pytest.raises(Exception):
        compare.run_comparison(small_cornell, ["power"], [2], ref, runs=0)


def test_measure_reports_how_concentrated_the_error_is():
    ref = compare.Reference(np.full((40, 50, 3), 0.5), None, "flat", None, "rendered")
    img = ref.image + 0.01
    spread = compare.measure(img, ref)
    assert spread["relmse"] == pytest.approx(1e-4 / 0.26)
    assert spread["relmse_top_share"] == pytest.approx(2 / 2000)  # 2 of 2000 pixels
    assert 0 < spread["flip"] < 0.1
    img[7, 9] = 100.0
    spiky = compare.measure(img, ref, flip=False)
    assert spiky["relmse_top_share"] > 0.99 and spiky["flip"] is None
