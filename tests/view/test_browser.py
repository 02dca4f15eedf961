"""The viewer's page in a real browser: headless Chromium, driven over its DevTools protocol
(tests/view/cdp.py), opens the page, waits for the first frame, switches the estimator,
drags a rectangle with the mouse, gives the new region its own estimator, shows the
variance map, and the page's state and screenshots show the image and the overlay changed. Skips where no Chromium is
installed (Debian: apt-get install chromium). MANYLIGHTS_VIEW_SCREENSHOTS=DIR keeps the
screenshots there."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from cdp import Browser, find_browser
from conftest import run

SET_ESTIMATOR = ("(() => { const s = document.getElementById('fEstimator'); s.value = '%s'; "
                 "s.dispatchEvent(new Event('change')); return true; })()")
IMAGE_RECT = ("(() => { const r = document.getElementById('image').getBoundingClientRect(); "
              "return [r.left, r.top, r.width, r.height]; })()")


def read_png(path: Path) -> np.ndarray:
    import OpenImageIO as oiio
    buf = oiio.ImageBuf(str(path))
    return np.asarray(buf.get_pixels(oiio.UINT8))[..., :3]


@pytest.fixture
def browser():
    exe = find_browser()
    if exe is None:
        pytest.skip("no Chromium installed (Debian: apt-get install chromium): the page is "
                    "tested without a browser in test_server.py only")
    return exe


def test_the_page_renders_switches_the_estimator_and_paints_a_rectangle(browser, viewer,
                                                                        tmp_path):
    v = viewer("uniform", spp=64)
    shots = Path(os.environ.get("MANYLIGHTS_VIEW_SCREENSHOTS", tmp_path))
    shots.mkdir(parents=True, exist_ok=True)

    async def go():
        b = Browser(browser, 1100, 760)
        try:
            await b.start()
            await b.navigate(v.url)
            await b.wait_for("window.viewer && viewer.frames > 0 && viewer.drawn > 0", 20)
            first = await b.evaluate("({run: viewer.frame.run, sum: viewer.pixelSum})")
            assert first["run"] == 1 and first["sum"] > 0   # an image, not a black canvas
            await b.screenshot(shots / "view-first-frame.png")

            assert await b.evaluate(SET_ESTIMATOR % "power")
            await b.wait_for("viewer.frame.run === 2 && viewer.frame.label === 'power' && "
                             "viewer.state.regions['0'].options.estimator === 'power'")

            await b.evaluate("document.getElementById('newRegion').click(), true")
            await b.wait_for("'1' in viewer.state.regions && viewer.tool === 'rect'")
            x, y, w, h = await b.evaluate(IMAGE_RECT)
            await b.drag(x + 0.21 * w, y + 0.26 * h, x + 0.59 * w, y + 0.74 * h)
            await b.wait_for("viewer.ids && viewer.ids.includes(1)")
            assert await b.evaluate(SET_ESTIMATOR % "tree")   # region 1 is selected
            await b.wait_for("viewer.frame.label === 'region 1: tree' && viewer.frame.spp_min >= 2")
            state = await b.evaluate("({errors: viewer.errors, sum: viewer.pixelSum, "
                                     "regions: viewer.state.regions, frames: viewer.frames})")
            await b.screenshot(shots / "view-painted.png")
            await b.evaluate("(() => { const s = document.getElementById('layer'); "
                             "s.value = 'variance'; s.dispatchEvent(new Event('change')); "
                             "return true; })()")
            await b.wait_for("document.getElementById('legend').textContent"
                             ".includes('relative variance')")
            await b.screenshot(shots / "view-variance.png")
            return first, state, (x, y, w, h)
        finally:
            await b.close()

    first, state, (x, y, w, h) = run(go())
    assert state["errors"] == []
    assert state["regions"]["1"]["options"]["estimator"] == "tree"
    assert state["regions"]["0"]["options"]["estimator"] == "power"
    # The server's map has the rectangle the mouse dragged: on 40 x 30 pixels, from (8.4, 7.8)
    # to (23.6, 22.2), so the pixels whose centres lie inside, columns 8..23 and rows 8..21.
    ids = v.session.ids()
    ys, xs = np.nonzero(ids == 1)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (8, 23, 8, 21)
    # Screenshots: the image area changed, and the region's border is drawn in yellow.
    a, b, c = (read_png(shots / n) for n in ("view-first-frame.png", "view-painted.png",
                                             "view-variance.png"))
    box = np.s_[int(y) + 2:int(y + h) - 2, int(x) + 2:int(x + w) - 2]
    assert np.abs(a[box].astype(int) - b[box].astype(int)).mean() > 1.0
    assert np.abs(c[box].astype(int) - b[box].astype(int)).mean() > 10.0   # the variance map
    yellow = (b[box][..., 0] > 200) & (b[box][..., 1] > 200) & (b[box][..., 2] < 60)
    assert yellow.sum() > 100
    assert not ((a[box][..., 0] > 200) & (a[box][..., 1] > 200) & (a[box][..., 2] < 60)).any()
