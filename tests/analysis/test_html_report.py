"""report.html opened in headless Chromium as a person would open it: it renders, every image
loads (a copy of the page gets a tiny script that writes the count of loaded images into
the DOM, read back with --dump-dom), the console stays silent, and it is self-contained.
Skipped, saying why, where no Chromium is installed (Debian: apt-get install chromium)."""

import re
import shutil
import subprocess

import pytest

BROWSERS = ("chromium", "chromium-browser", "google-chrome")

COUNTER = """<script>
window.addEventListener("load", function () {
  var ok = 0, all = document.images;
  for (var i = 0; i < all.length; i++)
    if (all[i].complete && all[i].naturalWidth > 0) ok++;
  document.body.setAttribute("data-images-loaded", ok + "/" + all.length);
});
</script>
</body>"""


def _browser() -> str:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no headless Chromium installed (apt-get install chromium)")


def _chromium(browser, *args, cwd):
    # --no-sandbox: the tests may run as root, where Chromium's sandbox refuses to start.
    return subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                           "--enable-logging=stderr", "--v=0", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_report_html_renders_with_every_image_and_no_console_error(first_compare, tmp_path):
    browser = _browser()
    _, out, _, _ = first_compare
    html = (out / "report.html").read_text(encoding="utf-8")
    # Self-contained: every image inline, nothing fetched from a file or the network.
    sources = re.findall(r'<img[^>]* src="([^"]*)"', html)
    assert len(sources) == 6 and all(s.startswith("data:image/png;base64,") for s in sources)
    assert not re.search(r'(href|src)="(?!data:)', html)
    page = tmp_path / "report.html"  # a copy elsewhere: nothing beside it to lean on
    assert html.count("</body>") == 1
    page.write_text(html.replace("</body>", COUNTER), encoding="utf-8")

    shot = tmp_path / "report.png"
    r = _chromium(browser, "--dump-dom", "--hide-scrollbars", "--window-size=1280,2400",
                  f"--screenshot={shot}", page.as_uri(), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    m = re.search(r'data-images-loaded="(\d+)/(\d+)"', r.stdout)
    assert m, r.stdout[:2000]
    assert m.group(1) == m.group(2) == "6", m.group(0)
    console = [ln for ln in r.stderr.splitlines() if ":CONSOLE" in ln]
    assert not console, console
    for text in ("Ranked by time to target", "uniform", "power", "Crops at equal time",
                 "relMSE against wall time", "machine", "95 %"):
        assert text in r.stdout, text

    assert shot.is_file(), r.stderr[-2000:]
    import numpy as np
    import OpenImageIO as oiio
    pixels = oiio.ImageBuf(str(shot)).get_pixels(oiio.UINT8).astype(np.int64)
    assert pixels.shape[:2] == (2400, 1280)
    # A page with tables and figures, not a blank or an error page: many distinct colours.
    rgb = (pixels[..., 0] << 16) | (pixels[..., 1] << 8) | pixels[..., 2]
    assert len(np.unique(rgb)) > 200
