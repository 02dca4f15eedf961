"""The selective tests' scene: cornell-36 at 48 x 32 (full_renders.W, H), one DeviceScene
per test module."""

import pytest

from manylights.renderer.passes import DeviceScene
from manylights.scene.mitsuba_xml import load_scene

from full_renders import CORNELL, H, W


@pytest.fixture(scope="module")
def scene():
    s = load_scene(CORNELL)
    s.sensor.width, s.sensor.height = W, H
    return s


@pytest.fixture(scope="module")
def ds(scene):
    return DeviceScene(scene)
