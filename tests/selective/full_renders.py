"""Full renders of the selective tests' scene (conftest.py), cached across tests: what a
region's pixels are compared with."""

from pathlib import Path

from manylights.renderer.loop import render
from manylights.renderer.passes import Renderer

CORNELL = Path(__file__).resolve().parents[2] / "scenes" / "cornell-36.xml"
W, H = 48, 32

_FULL = {}


def full(scene, ds, options, spp, seed):
    """A full render of the whole image (cached across tests)."""
    key = (options, spp, seed)
    if key not in _FULL:
        _FULL[key] = render(scene, options, spp=spp, seed=seed,
                            renderer=Renderer(scene, options, device_scene=ds))
    return _FULL[key]
