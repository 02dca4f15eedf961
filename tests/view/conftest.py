"""What the viewer's tests share: a small copy of the Cornell scene in a folder of its own
(the folder the viewer may write into and serve from), and a running viewer."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

pytest.importorskip("aiohttp", reason="the viewer needs aiohttp (pip install '.[view]')")

from view_helpers import small_scene  # noqa: E402


@pytest.fixture
def scene_file(tmp_path) -> Path:
    folder = tmp_path / "scene"
    folder.mkdir()
    return small_scene(folder)


@pytest.fixture
def viewer(scene_file):
    """A factory of running viewers (ServerThread) on the small scene, closed at the end."""
    from manylights.renderer.options import RenderOptions
    from manylights.view.server import ServerThread
    from manylights.view.session import Session
    started = []

    def start(estimator="uniform", spp=4, **kw):
        s = Session(scene_file, options=RenderOptions(estimator), spp=spp, **kw)
        t = ServerThread(s)
        started.append(t)
        return t

    yield start
    for t in started:
        t.close()


def run(coro):
    return asyncio.run(coro)
