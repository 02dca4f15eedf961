"""Exit statuses a script can trust: 0 finished, 2 bad input, 130 after Ctrl-C (SIGINT) and
143 after SIGTERM, the partial output written as for any stop."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from manylights.renderer.output import RESUME_ATTRIBUTE, read_exr

from processes import catches

ROOT = Path(__file__).resolve().parents[2]
CORNELL = ROOT / "scenes" / "cornell-36.xml"


def small_cornell(folder: Path, width=32, height=24) -> Path:
    text = CORNELL.read_text().replace('name="width" value="256"', f'name="width" value="{width}"')
    text = text.replace('name="height" value="256"', f'name="height" value="{height}"')
    p = folder / "cornell-small.xml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_stopped_render_writes_its_partial_output_and_says_how_it_stopped(tmp_path, signum,
                                                                            status):
    scene = small_cornell(tmp_path)
    out = tmp_path / "out.exr"
    proc = subprocess.Popen([sys.executable, "-m", "manylights", "render", str(scene), "-q",
                             "--spp", "100000", "--pass-size", "1", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    # Python catches SIGINT from its start; the render's own handlers are installed together,
    # SIGTERM's last, just before the first pass.
    while not catches(proc.pid, signal.SIGTERM):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < 120, "the render never installed its SIGTERM handler"
        time.sleep(0.05)
    time.sleep(1.0)          # let it compile and render some passes
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    assert "Traceback" not in err and "stopping after this pass" in err
    ch, meta = read_exr(out)
    done = int(meta["manylights:spp"])
    assert meta["manylights:partial"] == 1 and 1 <= done < 100000
    assert (ch["samples"] == done).all()
    assert (out.parent / meta[RESUME_ATTRIBUTE]).is_file()
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["partial"] and record["spp"] == done
    assert out.with_suffix(".png").stat().st_size > 0


def test_a_finished_render_exits_0_and_bad_input_2(tmp_path):
    scene = small_cornell(tmp_path, 8, 6)
    r = subprocess.run([sys.executable, "-m", "manylights", "render", str(scene), "-q",
                        "--spp", "1", "-o", str(tmp_path / "o.exr")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "manylights", "render", str(scene), "-q",
                        "--spp", "0"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr


@pytest.mark.parametrize("argv", [["--help"], ["render", "--help"]])
def test_help_documents_the_exit_statuses(argv):
    r = subprocess.run([sys.executable, "-m", "manylights", *argv], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())
    for needle in ("exit status: 0 finished", "2 bad input", "130 after Ctrl-C",
                   "143 after SIGTERM"):
        assert needle in text, (needle, text)
