"""A small client of headless Chromium's DevTools protocol (CDP) over a WebSocket, with
aiohttp's client: start the browser, open a page, evaluate JavaScript in it, send mouse
events, take a screenshot. Enough for the viewer's browser test, nothing more."""

from __future__ import annotations

import asyncio
import base64
import itertools
import json
import re
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import aiohttp

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
LISTENING = re.compile(r"DevTools listening on (ws://\S+)")


def find_browser() -> str | None:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


class Browser:
    """A headless Chromium with one page target, driven over CDP."""

    def __init__(self, executable: str, width: int = 1280, height: int = 900):
        self.profile = tempfile.TemporaryDirectory(prefix="manylights-cdp-")
        self.proc = subprocess.Popen(
            [executable, "--headless=new", "--no-sandbox", "--disable-gpu",
             "--no-first-run", "--no-default-browser-check", "--disable-extensions",
             "--disable-background-networking", "--disable-dev-shm-usage",
             f"--user-data-dir={self.profile.name}", "--remote-debugging-port=0",
             f"--window-size={width},{height}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.ids = itertools.count(1)
        self.http = None
        self.ws = None
        self.events: list[dict] = []

    async def start(self, timeout: float = 20.0) -> None:
        loop = asyncio.get_running_loop()
        browser_ws = await asyncio.wait_for(loop.run_in_executor(None, self._listening), timeout)
        port = re.match(r"ws://[^:/]+:(\d+)/", browser_ws).group(1)
        self.http = aiohttp.ClientSession()
        async with self.http.get(f"http://127.0.0.1:{port}/json/list") as r:
            targets = await r.json(content_type=None)
        page = next(t for t in targets if t.get("type") == "page")
        self.ws = await self.http.ws_connect(page["webSocketDebuggerUrl"], max_msg_size=0)
        await self.call("Page.enable")
        await self.call("Runtime.enable")

    def _listening(self) -> str:
        lines = []
        for line in self.proc.stderr:
            lines.append(line)
            m = LISTENING.search(line)
            if m:
                # Keep reading what it prints, so that a full pipe never blocks it.
                threading.Thread(target=self.proc.stderr.read, daemon=True).start()
                return m.group(1)
        raise RuntimeError("chromium exited before listening: " + "".join(lines[-5:]))

    async def call(self, method: str, **params) -> dict:
        i = next(self.ids)
        await self.ws.send_str(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            msg = await self.ws.receive()
            if msg.type != aiohttp.WSMsgType.TEXT:
                raise RuntimeError(f"the DevTools connection closed ({msg.type})")
            data = json.loads(msg.data)
            if data.get("id") == i:
                if "error" in data:
                    raise RuntimeError(f"{method}: {data['error']}")
                return data.get("result", {})
            self.events.append(data)

    async def evaluate(self, expression: str):
        r = await self.call("Runtime.evaluate", expression=expression, returnByValue=True,
                            awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails'].get('text')} "
                               f"{r['exceptionDetails'].get('exception', {}).get('description')}")
        return r["result"].get("value")

    async def wait_for(self, expression: str, timeout: float = 15.0, interval: float = 0.05):
        """Poll `expression` until it is truthy; its value."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while True:
            v = await self.evaluate(expression)
            if v:
                return v
            if loop.time() > end:
                raise TimeoutError(f"waited {timeout} s for: {expression}")
            await asyncio.sleep(interval)

    async def navigate(self, url: str) -> None:
        await self.call("Page.navigate", url=url)

    async def mouse(self, kind: str, x: float, y: float, buttons: int = 1) -> None:
        await self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left",
                        buttons=buttons, clickCount=1)

    async def drag(self, x0: float, y0: float, x1: float, y1: float, steps: int = 6) -> None:
        await self.mouse("mouseMoved", x0, y0, 0)
        await self.mouse("mousePressed", x0, y0)
        for k in range(1, steps + 1):
            await self.mouse("mouseMoved", x0 + (x1 - x0) * k / steps,
                             y0 + (y1 - y0) * k / steps)
        await self.mouse("mouseReleased", x1, y1, 0)

    async def screenshot(self, path: Path) -> Path:
        r = await self.call("Page.captureScreenshot", format="png")
        Path(path).write_bytes(base64.b64decode(r["data"]))
        return Path(path)

    async def close(self) -> None:
        if self.ws is not None:
            await self.ws.close()
        if self.http is not None:
            await self.http.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        # Chromium's helper processes can outlive the browser's by a moment and still write
        # to the profile: a few tries, then leave what remains of the temporary folder.
        for _ in range(10):
            try:
                self.profile.cleanup()
                return
            except OSError:
                await asyncio.sleep(0.2)
        shutil.rmtree(self.profile.name, ignore_errors=True)
