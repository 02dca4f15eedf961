"""The scene generator's light size options: a fixed side, or a fixed total light area (the
side shrinking as 1/sqrt(N)), with the total power the same whatever N."""

import math

import numpy as np
import pytest

from manylights.buffers import light_power
from manylights.errors import ManylightsError
from manylights.generate import ManyLightsSpec, many_lights_xml
from manylights.xmlscene import parse_scene_string


def lights_of(spec):
    return parse_scene_string(many_lights_xml(spec), path="<generated>").lights


@pytest.mark.parametrize("n", [10, 1000])
def test_total_light_area_is_kept(n):
    spec = ManyLightsSpec(lights=n, total_light_area=2.5, width=8, height=6)
    assert spec.side == pytest.approx(math.sqrt(2.5 / n))
    lights = lights_of(spec)
    assert len(lights) == n
    np.testing.assert_allclose(lights.area, spec.side**2, rtol=1e-6)
    assert lights.area.sum() == pytest.approx(2.5, rel=1e-6)


def test_total_power_does_not_depend_on_size_or_count():
    """The same at one N whatever the size (the radiance scales as 1/side^2); across N equal
    but for the random tints' mean luminance."""
    def total(n, **kw):
        return light_power(lights_of(ManyLightsSpec(lights=n, width=8, height=6, **kw))).sum()

    for n in (10, 1000):
        fixed = total(n)
        assert total(n, total_light_area=2.5) == pytest.approx(fixed, rel=1e-5)
        assert total(n, total_light_area=0.1) == pytest.approx(fixed, rel=1e-5)
    assert total(1000) == pytest.approx(total(10), rel=0.05)


def test_fixed_side_by_default():
    spec = ManyLightsSpec(lights=50, light_size=0.1, width=8, height=6)
    assert spec.side == 0.1
    np.testing.assert_allclose(lights_of(spec).area, 0.01, rtol=1e-6)


@pytest.mark.parametrize("area", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_total_area_is_refused(area):
    with pytest.raises(ManylightsError, match="total light area"):
        ManyLightsSpec(lights=10, total_light_area=area).validate()


def test_side_too_large_is_refused():
    with pytest.raises(ManylightsError, match="light size"):
        ManyLightsSpec(lights=1, total_light_area=100.0).validate()
