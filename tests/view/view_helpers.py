"""What the viewer's tests share without fixtures: a small copy of the Cornell scene."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"
W, H = 40, 30


def small_scene(folder: Path, width: int = W, height: int = H) -> Path:
    text = CORNELL.read_text()
    text = text.replace('name="width" value="256"', f'name="width" value="{width}"')
    text = text.replace('name="height" value="256"', f'name="height" value="{height}"')
    assert f'value="{width}"' in text and f'value="{height}"' in text
    path = folder / "small.xml"
    path.write_text(text)
    return path
