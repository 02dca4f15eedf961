"""How quickly `manylights view` answers: the first frame of cornell-36 after the command
starts (kernel caches warm), and, while it renders, how long a request waits for its
acknowledgement and for the first frame of its new settings.

    python benchmarks/viewer_latency.py [--quick] [--repeats 3] [--requests 20] [--json OUT.json]

Each repeat starts `manylights view SCENE` as a user does (a fresh process), reads the URL it
prints and connects a WebSocket client (manylights.view.client, what the page does): the
times run from the process's start to the URL printed, to the page's connection, and to the
first frame received. One untimed start first fills the kernel caches. On the last
repeat's server, rendering towards far more spp than the test waits for, requests are sent
one at a time, each after the previous one's new frame: camera orbits (every pixel
restarts) and estimator switches between two estimators (both programs built by then). For
each: ack, the time from sending to the server's acknowledgement (the change applied; the
running pass told to stop), and restart, the time to the first frame rendered with it (the
running pass finished, the first pass of the new settings rendered and sent).
"""

from __future__ import annotations

import argparse
import asyncio
import re
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_common import machine, median, print_and_save, section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "cornell-36.xml"
URL = re.compile(r"(http://\S+/\?token=\S+)")


def start_viewer(scene: Path, estimator: str, spp: int):
    """(process, its start time, seconds to the printed URL, URL) of a fresh
    `manylights view`."""
    cmd = [sys.executable, "-m", "manylights", "view", str(scene), "--estimator", estimator,
           "--spp", str(spp)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)
    for line in proc.stdout:
        m = URL.search(line)
        if m:
            return proc, t0, time.perf_counter() - t0, m.group(1)
    proc.wait()
    raise RuntimeError(f"manylights view exited ({proc.returncode}): {proc.stderr.read()[-500:]}")


def stop(proc) -> None:
    proc.terminate()
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


async def first_frame(url: str, t0: float) -> dict:
    from manylights.view.client import ViewerClient
    c = ViewerClient(url)
    await c.__aenter__()
    connected = time.perf_counter() - t0
    h = await c.frame(timeout=120)
    return {"client": c, "connected": connected, "first_frame": h["received"] - t0,
            "first_frame_spp": h["spp_max"], "device": c.state.get("device")}


async def request_latencies(c, n: int, estimators: tuple[str, str]) -> dict:
    """Ack and restart seconds of n camera orbits and n estimator switches."""
    out = {"orbit": [], "estimator": []}
    for i in range(n):
        for kind in ("orbit", "estimator"):
            if kind == "orbit":
                msg = {"type": "camera", "action": "orbit", "yaw": 0.02 * (-1) ** i, "pitch": 0.0}
            else:
                msg = {"type": "region", "id": 0,
                       "options": {"estimator": estimators[(i + 1) % 2]}}
            n0 = len(c.frames)
            t0 = time.perf_counter()
            ack = await c.request(msg)
            t_ack = time.perf_counter() - t0
            h = await c.frame(lambda h, v=ack["version"]: h["version"] >= v, after=n0,
                              timeout=120)
            out[kind].append((t_ack, h["received"] - t0, h["frame_seconds"]))
    return out


async def one_start(scene: Path, estimators, requests: int) -> dict:
    """Start a viewer, time its first frame, then (if `requests`) its requests' latency."""
    proc, t0, t_url, url = start_viewer(scene, estimators[0], 1 << 20)
    try:
        f = await first_frame(url, t0)
        res = {"url": t_url, **{k: v for k, v in f.items() if k != "client"}}
        if requests:
            res["latency"] = await request_latencies(f["client"], requests, estimators)
        res["device"] = f["client"].state.get("device")
        await f["client"].close()
        return res
    finally:
        stop(proc)


def summary(values) -> dict:
    v = sorted(values)
    return {"median ms": 1000 * median(v), "p90 ms": 1000 * v[int(0.9 * (len(v) - 1))],
            "max ms": 1000 * v[-1]}


def run(quick: bool = False, repeats: int = 3, requests: int = 20, scene: Path = SCENE,
        estimators=("uniform", "power")) -> dict:
    if quick:
        repeats, requests = 1, 4
    proc, t0, _, url = start_viewer(scene, estimators[0], 1 << 20)   # fills the caches

    async def warm():
        f = await first_frame(url, t0)
        await request_latencies(f["client"], 1, estimators)
        await f["client"].close()
    try:
        asyncio.run(warm())
    finally:
        stop(proc)

    starts, lat = [], None
    for k in range(repeats):
        r = asyncio.run(one_start(scene, estimators, requests if k == repeats - 1 else 0))
        lat = r.pop("latency", lat)
        starts.append(r)
    rows = [{"measure": "URL printed (s after the command starts)",
             "median": median([s["url"] for s in starts])},
            {"measure": "page connected (s)", "median": median([s["connected"] for s in starts])},
            {"measure": "first frame received (s)",
             "median": median([s["first_frame"] for s in starts])}]
    runs = ", ".join(f"{s['first_frame']:.2f}" for s in starts)
    lat_rows = []
    for kind, values in lat.items():
        for i, what in ((0, "ack"), (1, "restart (first new frame)")):
            lat_rows.append({"request": f"{kind}: {what}", **summary([v[i] for v in values])})
        lat_rows.append({"request": f"{kind}: the new frame's render", **summary(
            [v[2] for v in values])})
    notes = [f"scene {scene.relative_to(ROOT) if scene.is_relative_to(ROOT) else scene}; "
             f"first frames {runs} s over {repeats} start(s) after one untimed start; "
             f"{starts[-1]['first_frame_spp']} spp in the last one's first frame.",
             f"{requests} requests of each kind, one at a time while rendering "
             f"(estimators {' and '.join(estimators)}); ack: send to acknowledgement; "
             f"restart: send to the first frame with the new settings received.",
             f"device: {starts[-1]['device']}; load average {machine()['load_average']}"]
    return section("Viewer latency", rows, notes,
                   tables=[{"title": "Requests while rendering", "rows": lat_rows}],
                   starts=starts, requests={k: [list(v) for v in vs] for k, vs in lat.items()},
                   machine=machine())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one start, 4 requests of each kind")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--requests", type=int, default=20)
    ap.add_argument("--scene", type=Path, default=SCENE)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    return print_and_save(run(args.quick, args.repeats, args.requests, args.scene.resolve()),
                          args.json)


if __name__ == "__main__":
    sys.exit(main())
