"""Region maps from each source, plan files and their one-line errors (no rendering)."""

from pathlib import Path

import numpy as np
import pytest

from manylights.errors import ManylightsError
from manylights.renderer.options import RenderOptions
from manylights.selective.maps import (Disc, MaskMap, Rect, ShapesMap, check_map, foveated_map,
                                       overlay_borders, read_mask, rect_map, region_borders,
                                       relative_variance, variance_map)
from manylights.selective.plan import Plan, Region, VarianceMap
from manylights.selective.plan_file import load_plan

ROOT = Path(__file__).resolve().parents[2]
PLANS = ROOT / "scenes" / "plans"


def write_image(path, pixels):
    import OpenImageIO as oiio
    pixels = np.ascontiguousarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    h, w, c = pixels.shape
    fmt = {np.dtype(np.uint8): oiio.UINT8, np.dtype(np.uint16): oiio.UINT16}.get(pixels.dtype,
                                                                                 oiio.FLOAT)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(w, h, c, fmt))
    assert out.write_image(pixels)
    out.close()


# ---- maps -------------------------------------------------------------------------------

def test_explicit_array_is_checked():
    a = np.zeros((32, 48), np.int64)
    a[:, 10:] = 300
    m = check_map(a, 48, 32)
    assert m.dtype == np.uint16 and np.array_equal(m, a)
    assert check_map(np.ones((32, 48)), 48, 32).dtype == np.uint8
    with pytest.raises(ManylightsError, match=r"the map is 40x32 pixels, the image is 48x32"):
        check_map(np.zeros((32, 40), np.uint8), 48, 32)
    with pytest.raises(ManylightsError, match="integers"):
        check_map(np.full((32, 48), 0.5), 48, 32)
    with pytest.raises(ManylightsError, match="0..65535"):
        check_map(np.full((32, 48), -1), 48, 32)


def test_rectangles_split_like_the_seed():
    """The half-red plan's `x < width / 2` (integer division), for even and odd widths."""
    for w in (48, 47):
        m = rect_map(w, 5, [(0, 0, 0.5, 1, 0)], background=1)
        x = np.arange(w)
        assert np.array_equal(m[2], np.where(x < w // 2, 0, 1))
    m = rect_map(10, 8, [(2, 1, 5, 3, 7)], background=0, units="pixels")
    assert set(zip(*np.nonzero(m == 7))) == {(y, x) for y in (1, 2) for x in (2, 3, 4)}


def test_foveated_rings_by_eccentricity():
    w, h = 64, 48
    m = foveated_map(w, h, center=(0.5, 0.5), radii=(0.1, 0.25, 0.4))
    y, x = np.mgrid[0:h, 0:w]
    d = np.hypot(x + 0.5 - 32, y + 0.5 - 24) / h    # radii are fractions of the height
    expect = np.select([d < 0.1, d < 0.25, d < 0.4], [0, 1, 2], 3)
    assert np.array_equal(m, expect)
    assert m[24, 32] == 0 and m[0, 0] == 3
    # Pixels and shapes painted in order: a later rectangle covers the disc.
    s = ShapesMap((Disc((32, 24), (10,), (1,), units="pixels"), Rect(0, 0, 0.25, 1, 2)),
                  background=0)
    from manylights.selective.maps import shapes_map
    m2 = shapes_map(s, w, h)
    assert m2[24, 32] == 1 and np.all(m2[:, :16] == 2) and m2[0, 63] == 0


def test_mask_grey_values_are_ids(tmp_path):
    ids = np.zeros((32, 48), np.uint8)
    ids[:, 24:] = 2
    ids[:8] = 1
    write_image(tmp_path / "m.png", ids)
    assert np.array_equal(read_mask(tmp_path / "m.png", 48, 32), ids)
    # A float EXR with integral values reads the same.
    write_image(tmp_path / "m.exr", ids.astype(np.float32))
    assert np.array_equal(read_mask(tmp_path / "m.exr", 48, 32), ids)


def test_mask_palette_sorted_colours(tmp_path):
    rgb = np.zeros((32, 48, 3), np.uint8)
    rgb[:, :16] = (255, 0, 0)       # red
    rgb[:, 16:32] = (0, 0, 255)     # blue
    rgb[:, 32:] = (255, 255, 255)   # white
    write_image(tmp_path / "p.png", rgb)
    m = read_mask(tmp_path / "p.png", 48, 32)
    # Sorted colours: (0, 0, 255) < (255, 0, 0) < (255, 255, 255).
    assert np.all(m[:, :16] == 1) and np.all(m[:, 16:32] == 0) and np.all(m[:, 32:] == 2)
    # A black-and-white mask (0 and 255 are not small ids) is a palette of two.
    bw = np.where(np.arange(48) < 20, 0, 255).astype(np.uint8)[None].repeat(32, 0)
    write_image(tmp_path / "bw.png", bw)
    assert np.array_equal(read_mask(tmp_path / "bw.png", 48, 32), (bw > 0).astype(np.uint8))
    assert read_mask(tmp_path / "bw.png", 48, 32, "values").max() == 255
    with pytest.raises(ManylightsError, match="grey integers"):
        read_mask(tmp_path / "p.png", 48, 32, "values")


def test_mask_of_the_wrong_size_names_both_sizes(tmp_path):
    write_image(tmp_path / "m.png", np.zeros((20, 30), np.uint8))
    with pytest.raises(ManylightsError, match=r"m.png is 30x20 pixels, the image is 48x32"):
        read_mask(tmp_path / "m.png", 48, 32)


def test_variance_map_quantiles_put_the_worst_pixels_last():
    rng = np.random.default_rng(0)
    r = rng.lognormal(size=(40, 50))
    m = variance_map(r, quantiles=(0.5, 0.9))
    assert abs((m == 0).mean() - 0.5) < 0.01 and abs((m == 2).mean() - 0.1) < 0.01
    assert r[m == 2].min() > r[m == 1].max() > r[m == 0].max() - 1e-12
    assert np.all(variance_map(np.ones((4, 4)), (0.5,)) == 0)
    # relative_variance is the pixel's expected share of relMSE.
    mean = np.array([[[1.0, 0.0, 2.0]]])
    var = np.array([[[0.5, 0.01, 0.4]]])
    expect = (0.5 / 1.01 + 0.01 / 0.01 + 0.4 / 4.01) / 3
    assert np.isclose(relative_variance(mean, var)[0, 0], expect)


def test_borders_and_overlay():
    m = rect_map(6, 4, [(0, 0, 3, 4, 1)], units="pixels")
    b = region_borders(m)
    assert np.array_equal(np.nonzero(b.any(axis=0))[0], [2]) and b[:, 2].all()
    rgb = overlay_borders(np.zeros((4, 6, 3)), m, exposure=1.0)
    assert np.all(rgb[:, 2] == [0.5, 0.5, 0.0]) and np.all(rgb[:, 3] == 0)


# ---- plans ----------------------------------------------------------------------------

def test_shipped_plans_load():
    hr = load_plan(PLANS / "half-red.toml")
    assert hr.regions[0].color == (1.0, 0.0, 0.0) and hr.regions[1].integrator == "path"
    m = hr.region_map(48, 32)
    assert np.all(m[:, :24] == 0) and np.all(m[:, 24:] == 1)
    fov = load_plan(PLANS / "foveated.toml")
    spp = [fov.regions[i].spp for i in range(4)]
    assert spp == sorted(spp, reverse=True) and len(set(spp)) == 4
    assert all(r.estimator == "power" for r in fov.regions.values())   # from [default]
    assert fov.region_map(64, 64)[32, 32] == 0
    var = load_plan(PLANS / "variance.toml")
    assert isinstance(var.map, VarianceMap) and var.budget > 0
    assert set(var.regions) == set(range(var.map.num_regions))
    assert all(r.spp == "auto" for r in var.regions.values())
    assert all(r.estimator == "auto" for r in var.regions.values())
    # "registry": every registered estimator, the cheapest per estimate first, then RIS 2
    # and 4.
    from manylights.lights.registry import REGISTRY
    from manylights.selective.plan import registry_order
    cands = var.map.candidate_options(var.default_options())
    order = [o.estimator for o in cands[:len(REGISTRY)]]
    assert order == registry_order(var.default_options()) and set(order) == set(REGISTRY)
    assert order[-1] == "all" and order.index("power") < order.index("ris")
    assert RenderOptions("power") in cands and RenderOptions("tree") in cands
    assert [o.candidates for o in cands[len(REGISTRY):]] == [2, 4]
    assert var.map.decisions == "held-out" and var.map.trial_share == 0.1
    assert var.map.floor_share == 0.4 and var.map.rounds == 3


def write_plan(tmp_path, text, name="plan.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = """
[map]
background = 1
[[map.shape]]
type = "rect"
min = [0, 0]
max = [0.5, 1]
id = 0
[region.0]
color = [1, 0, 0]
[region.1]
estimator = "power"
spp = 4
"""


@pytest.mark.parametrize("edit, key, message", [
    (("estimator = \"power\"", "estimator = \"fast\""), "region.1.estimator", "unknown estimator 'fast'"),
    (("spp = 4", "spp = -3"), "region.1.spp", "at least 1"),
    (("id = 0", "id = 5"), "map.shape[0].id", "id 5 not in the region table (it has 0, 1)"),
    (("background = 1", "background = 1\nsize = 3"), "map.size", "unknown key"),
    (("spp = 4", "spp = 4\nspeed = 2"), "region.1.speed", "unknown key"),
    (("[region.1]", "[region.one]"), "region.one", "a region id is an integer"),
    (("spp = 4", "spp = 4.5"), "region.1.spp", "expected an integer"),
    (("color = [1, 0, 0]", "color = [1, 0, 0]\nspp = 3"), "region.0.spp", "constant-colour"),
    (("type = \"rect\"", "type = \"star\""), "map.shape[0].type", "rect or disc"),
    (("spp = 4", "spp = 4\nintegrator = \"bdpt\""), "region.1.integrator", "unknown integrator"),
])
def test_plan_errors_name_the_file_and_the_key(tmp_path, edit, key, message):
    assert edit[0] in GOOD
    p = write_plan(tmp_path, GOOD.replace(*edit, 1))
    with pytest.raises(ManylightsError) as e:
        load_plan(p)
    text = str(e.value)
    assert "\n" not in text
    assert text.startswith(f"{p}: {key}: "), text
    assert message in text, text


def test_plan_file_errors(tmp_path):
    load_plan(write_plan(tmp_path, GOOD))
    with pytest.raises(ManylightsError, match="not valid TOML"):
        load_plan(write_plan(tmp_path, "[map\n"))
    with pytest.raises(ManylightsError, match="cannot read the plan"):
        load_plan(tmp_path / "missing.toml")
    with pytest.raises(ManylightsError, match=r"map: give exactly one of mask, shape or variance"):
        load_plan(write_plan(tmp_path, GOOD.replace("[map]", "[map]\nmask = \"m.png\"")))
    # A variance map needs a region per quantile bin.
    text = ("[map]\nvariance = { pilot_spp = 4, quantiles = [0.5, 0.9] }\n"
            "[region.0]\n[region.1]\n")
    with pytest.raises(ManylightsError, match=r"map.variance.quantiles: id 2 not in the region"):
        load_plan(write_plan(tmp_path, text))
    with pytest.raises(ManylightsError, match=r"region.1.spp: \"auto\" needs a variance map"):
        load_plan(write_plan(tmp_path, GOOD.replace("spp = 4", "spp = \"auto\"")))


def test_mask_plan_path_is_relative_to_the_plan_and_checked(tmp_path):
    (tmp_path / "sub").mkdir()
    ids = np.zeros((32, 48), np.uint8)
    ids[:, 30:] = 1
    write_image(tmp_path / "sub" / "mask.png", ids)
    p = write_plan(tmp_path / "sub", "[map]\nmask = \"mask.png\"\n[region.0]\n[region.1]\n")
    plan = load_plan(p)
    assert isinstance(plan.map, MaskMap)
    assert np.array_equal(plan.region_map(48, 32), ids)
    with pytest.raises(ManylightsError, match=r"plan.toml: map.mask: .*mask.png is 48x32 pixels, "
                                              r"the image is 64x32"):
        plan.region_map(64, 32)
    # Ids in the mask that the table lacks are named.
    p2 = write_plan(tmp_path / "sub", "[map]\nmask = \"mask.png\"\n[region.0]\n", "p2.toml")
    with pytest.raises(ManylightsError, match=r"p2.toml: map: id 1 not in the region table"):
        load_plan(p2).region_map(48, 32)


def test_api_plans():
    plan = Plan([Region(0, color=(1, 0, 0)), Region(1, spp=8)], map=np.eye(4, dtype=np.uint8))
    assert plan.name == "<plan>"
    assert np.array_equal(plan.region_map(4, 4), np.eye(4))
    with pytest.raises(ManylightsError, match=r"<plan>: map: id 2 not in the region table"):
        Plan([Region(0), Region(1)], map=np.full((4, 4), 2)).region_map(4, 4)
    with pytest.raises(ManylightsError, match="region.1: region id given twice"):
        Plan([Region(1), Region(1)])
    with pytest.raises(ManylightsError, match="region.0.estimator: unknown estimator"):
        Plan([Region(0, estimator="nope")])
    # Defaults fill what a region leaves unset.
    p = Plan([Region(0), Region(1, estimator="uniform")], defaults={"estimator": "power", "spp": 3})
    assert p.regions[0].estimator == "power" and p.regions[1].estimator == "uniform"
    assert p.regions[0].spp == 3 and p.default_options().estimator == "power"


VARIANCE = """
budget = 16
[map]
variance = { pilot_spp = 4, quantiles = [0.5], estimators = ["power", { estimator = "ris", candidates = 4 }] }
[default]
estimator = "power"
spp = "auto"
[region.0]
estimator = "auto"
[region.1]
"""


@pytest.mark.parametrize("edit, key, message", [
    (("\"power\", {", "\"fast\", {"), "map.variance.estimators[0]", "unknown estimator 'fast'"),
    (("candidates = 4", "candidates = 4, speed = 1"), "map.variance.estimators[1].speed",
     "unknown key"),
    (("candidates = 4", "candidates = 0"), "map.variance.estimators[1]", "candidates must be"),
    (("{ estimator = \"ris\", candidates = 4 }", "{ candidates = 4 }"),
     "map.variance.estimators[1]", "needs an estimator"),
    (("estimators = [", "trial_stride = 0, estimators = ["), "map.variance.trial_stride",
     "1..64"),
    (("estimators = [", "rounds = 0, estimators = ["), "map.variance.rounds", "1..8"),
    (("estimators = [", "floor_share = 1, estimators = ["), "map.variance.floor_share",
     "[0, 1)"),
    (("estimators = [", "floor_share = \"a\", estimators = ["), "map.variance.floor_share",
     "expected a number"),
    (("estimators = [", "rounds = 2.5, estimators = ["), "map.variance.rounds", "integer"),
    (("[\"power\", { estimator = \"ris\", candidates = 4 }]", "[]"),
     "map.variance.estimators", "expected a list"),
    (("[region.1]", "[region.1]\nestimator = \"fastest\""), "region.1.estimator",
     "unknown estimator"),
])
def test_variance_plan_estimator_errors(tmp_path, edit, key, message):
    load_plan(write_plan(tmp_path, VARIANCE))
    assert edit[0] in VARIANCE
    p = write_plan(tmp_path, VARIANCE.replace(*edit, 1))
    with pytest.raises(ManylightsError) as e:
        load_plan(p)
    assert str(e.value).startswith(f"{p}: {key}: ") and message in str(e.value), str(e.value)


def test_auto_estimator_needs_candidates(tmp_path):
    text = VARIANCE.replace(', estimators = ["power", { estimator = "ris", candidates = 4 }]', "")
    with pytest.raises(ManylightsError, match=r"region.0.estimator: \"auto\" needs a variance "
                                              r"map with estimators"):
        load_plan(write_plan(tmp_path, text))
    with pytest.raises(ManylightsError, match=r"region.0.estimator: \"auto\" needs"):
        Plan([Region(0, estimator="auto")])
    plan = load_plan(write_plan(tmp_path, VARIANCE))
    assert plan.map.rounds == 1
    assert load_plan(write_plan(tmp_path, VARIANCE.replace("estimators = [", "rounds = 3, "
                                                           "estimators = ["))).map.rounds == 3
    assert plan.regions[0].estimator == "auto" and plan.regions[1].estimator == "power"
    assert plan.map.estimators == ((("estimator", "power"),),
                                   (("candidates", 4), ("estimator", "ris")))
    # A default estimator "auto" leaves the pilot's default to the render's options.
    d = Plan([Region(0), Region(1)], map=VarianceMap(quantiles=(0.5,), estimators=("power",)),
             defaults={"estimator": "auto"})
    assert d.regions[0].estimator == "auto" and d.default_options(RenderOptions("tree")) == \
        RenderOptions("tree")
