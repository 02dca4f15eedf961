"""A Python client of a viewer's WebSocket (what the page does, without a browser): send
requests and wait for their answers, wait for frames. For tests, benchmarks and scripts.

    async with ViewerClient(url) as v:
        frame = await v.frame(lambda h: h["converged"])
        await v.request({"type": "region", "id": 0, "options": {"estimator": "tree"}})
"""

from __future__ import annotations

import asyncio
import json
import time
from urllib.parse import parse_qs, urlsplit

import aiohttp

from manylights.view.protocol import decode


class RequestError(Exception):
    """The server answered a request with an error."""


class ViewerClient:
    def __init__(self, url: str):
        parts = urlsplit(url)
        self.token = parse_qs(parts.query).get("token", [""])[0]
        self.ws_url = f"ws://{parts.netloc}/ws?token={self.token}"
        self.http: aiohttp.ClientSession | None = None
        self.ws = None
        self.seq = 0
        self.state: dict | None = None
        self.status: dict | None = None
        self.ids = None                  # the region map, as last sent (1-D uint8)
        self.frames: list[dict] = []     # every frame header received, in order
        self.layers: dict = {}           # the last frame's layers
        self.texts: list[dict] = []      # every text message received
        self.errors: list[dict] = []
        self._answers: dict[int, dict] = {}
        self._changed = asyncio.Event()
        self._reader = None

    async def __aenter__(self) -> "ViewerClient":
        self.http = aiohttp.ClientSession()
        self.ws = await self.http.ws_connect(self.ws_url, max_msg_size=0)
        self._reader = asyncio.create_task(self._read())
        await self.wait(lambda: self.state is not None)
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def close(self) -> None:
        if self.ws is not None:
            await self.ws.close()
        if self._reader is not None:
            await asyncio.gather(self._reader, return_exceptions=True)
        if self.http is not None:
            await self.http.close()

    async def _read(self) -> None:
        async for msg in self.ws:
            if msg.type == aiohttp.WSMsgType.TEXT:
                m = json.loads(msg.data)
                self.texts.append(m)
                if m["type"] == "state":
                    self.state = m
                    self.status = m["status"]
                elif m["type"] == "status":
                    self.status = m
                elif m["type"] in ("ack", "error"):
                    if m["type"] == "error":
                        self.errors.append(m)
                    if m.get("seq") is not None:
                        self._answers[m["seq"]] = m
            elif msg.type == aiohttp.WSMsgType.BINARY:
                header, layers = decode(msg.data)
                header["received"] = time.perf_counter()
                if header["type"] == "regions":
                    self.ids = layers["ids"]
                else:
                    self.frames.append(header)
                    self.layers = layers
            self._changed.set()
        self._changed.set()

    async def wait(self, predicate, timeout: float = 20.0):
        """Wait until predicate() is truthy; its value."""
        end = time.perf_counter() + timeout
        while not (v := predicate()):
            if self.ws.closed and self._reader.done():
                raise ConnectionError("the viewer closed the connection")
            left = end - time.perf_counter()
            if left <= 0:
                raise TimeoutError("waited too long for the viewer")
            self._changed.clear()
            try:
                await asyncio.wait_for(self._changed.wait(), left)
            except asyncio.TimeoutError:
                pass
        return v

    async def send(self, msg: dict) -> int:
        self.seq += 1
        await self.ws.send_str(json.dumps(dict(msg, seq=self.seq)))
        return self.seq

    async def request(self, msg: dict, timeout: float = 20.0) -> dict:
        """Send `msg` and wait for its answer: the ack, or RequestError with the message."""
        seq = await self.send(msg)
        answer = await self.wait(lambda: self._answers.get(seq), timeout)
        if answer["type"] == "error":
            raise RequestError(answer["message"])
        return answer

    async def frame(self, predicate=lambda h: True, timeout: float = 20.0, after: int = 0):
        """The first frame header, of those after the first `after` received, for which
        predicate(header) holds."""
        def found():
            return next((h for h in self.frames[after:] if predicate(h)), None)
        return await self.wait(found, timeout)
