"""Helpers of the analysis tests: running `manylights`, and small versions of cornell-36."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"


def run(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "manylights", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=600, env=env)


def small_cornell(folder: Path, width: int, height: int) -> Path:
    """cornell-36 at width x height with the emitters hidden from the camera. At small sizes
    a pixel that sees a sliver of a small emitter is hit rarely and hard by camera rays, the
    same for every estimator; hiding them leaves the light-selection noise the tests are
    about (and keeps a short reference quiet enough)."""
    text = CORNELL.read_text()
    text = text.replace('name="width" value="256"', f'name="width" value="{width}"')
    text = text.replace('name="height" value="256"', f'name="height" value="{height}"')
    text = text.replace('<integrator type="direct"/>',
                        '<integrator type="direct"><boolean name="hide_emitters" value="true"/>'
                        '</integrator>')
    assert f'value="{width}"' in text and "hide_emitters" in text
    p = folder / f"cornell-{width}x{height}.xml"
    p.write_text(text)
    return p
