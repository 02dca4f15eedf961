"""`manylights view` from the command line: it prints a loopback URL with a token, serves the
page there, and stops cleanly on SIGTERM; bad input is one line and exit status 2."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import urllib.error
import urllib.request

from manylights.cli import main


def test_the_command_prints_a_url_with_a_token_and_stops_on_sigterm(scene_file):
    proc = subprocess.Popen([sys.executable, "-m", "manylights", "view", str(scene_file),
                             "--estimator", "power", "--spp", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = None
        for line in proc.stdout:
            m = re.search(r"(http://127\.0\.0\.1:\d+)/\?token=([\w-]{20,})", line)
            if m:
                url, token = m.groups()
                break
        assert url, proc.stderr.read()
        with urllib.request.urlopen(f"{url}/?token={token}", timeout=10) as r:
            assert r.status == 200 and b"manylights view" in r.read()
        try:
            urllib.request.urlopen(url + "/", timeout=10)
            raise AssertionError("served without the token")
        except urllib.error.HTTPError as e:
            assert e.code == 403
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_bad_input_is_one_line_and_status_2(scene_file, tmp_path, capsys):
    cases = [([str(tmp_path / "missing.xml")], "missing.xml"),
             ([str(scene_file), "--spp", "0"], "spp"),
             ([str(scene_file), "--port", "70000"], "--port"),
             ([str(scene_file), "--reference", str(tmp_path / "nope.exr")], "nope.exr"),
             ([str(scene_file), "--out", str(tmp_path / "no-folder")], "no-folder")]
    for argv, word in cases:
        assert main(["view", *argv]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and err.startswith("manylights: error:") and word in err, err
