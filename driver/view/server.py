"""The viewer's web server (aiohttp): the page, one WebSocket per open page, and downloads
of the files the session exported.

Bound to 127.0.0.1 unless told otherwise, and every request needs the session's random
token, as Jupyter's: in the URL the server prints (`?token=...`), after which the page's
cookie carries it. A request without it is refused (403). Nothing is served from disk but
the files this session wrote into the scene's folder; the page is package data.

Rendering runs in the session's own thread; this server's event loop only moves messages,
so a render never blocks it. Each page gets the newest frame when it is ready for one
(frames a slow page misses are dropped, never queued), its requests answered in order."""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import secrets
import signal
import sys
import threading
from collections import deque
from importlib import resources

from aiohttp import WSMsgType, web

from manylights.errors import ManylightsError
from manylights.view import protocol
from manylights.view.session import Frame, Session

LAYERS = ("rgb", "variance", "spp")
# Requests that change what every page shows: each is followed by the state to all pages.
_BROADCAST = {"region", "delete_region", "clear_regions", "paint", "camera", "restart",
              "pause"}
MAX_REQUEST_BYTES = 4 << 20


def page() -> bytes:
    return resources.files("manylights.view").joinpath("static/index.html").read_bytes()


class _Page:
    """One connected page: what it is sent, from the render thread and from the loop."""

    def __init__(self, ws: web.WebSocketResponse, loop: asyncio.AbstractEventLoop):
        self.ws, self.loop = ws, loop
        self.queue: deque = deque()
        self.pending: Frame | None = None
        self.ready = asyncio.Event()
        self.layers = {"rgb"}
        self.ids_sent = None

    # Called from the render thread.
    def frame(self, frame: Frame) -> None:
        self._soon(self._set_frame, frame)

    def message(self, msg: dict) -> None:
        self._soon(self.push, msg)

    def _soon(self, fn, arg) -> None:
        try:
            self.loop.call_soon_threadsafe(fn, arg)
        except RuntimeError:   # the loop has closed: the server is stopping
            pass

    # Called on the loop.
    def _set_frame(self, frame: Frame) -> None:
        self.pending = frame
        self.ready.set()

    def push(self, item) -> None:
        self.queue.append(item)
        self.ready.set()

    def push_regions(self, ids) -> None:
        if ids is not self.ids_sent:
            self.ids_sent = ids
            h, w = ids.shape
            self.push(protocol.encode({"type": "regions", "width": w, "height": h},
                                      {"ids": (ids.astype("u1").tobytes(), "u8")}))

    async def send_loop(self) -> None:
        try:
            await self._send_all()
        except (ConnectionError, RuntimeError):   # the page went away mid-send
            pass

    async def _send_all(self) -> None:
        ws = self.ws
        while not ws.closed:
            await self.ready.wait()
            self.ready.clear()
            while self.queue:
                item = self.queue.popleft()
                if isinstance(item, bytes):
                    await ws.send_bytes(item)
                else:
                    await ws.send_str(json.dumps(item, allow_nan=False))
            f, self.pending = self.pending, None
            if f is not None:
                layers = {k: (f.layers[k], "f32") for k in LAYERS if k in self.layers}
                await ws.send_bytes(protocol.encode(f.header, layers))


class ViewerServer:
    """The server of `session` on host:port (port 0: a free one)."""

    def __init__(self, session: Session, host: str = "127.0.0.1", port: int = 0,
                 token: str | None = None):
        self.session = session
        self.host, self.port = host, port
        self.token = token or secrets.token_urlsafe(24)
        self.pages: set[_Page] = set()
        self._page = page()
        self._runner: web.AppRunner | None = None
        self.app = web.Application(middlewares=[self._auth], client_max_size=MAX_REQUEST_BYTES)
        self.app.router.add_get("/", self._index)
        self.app.router.add_get("/ws", self._websocket)
        self.app.router.add_get("/files/{name}", self._file)

    @property
    def cookie(self) -> str:
        return f"manylights_token_{self.port}"

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/?token={self.token}"

    async def start(self) -> str:
        self._runner = web.AppRunner(self.app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = self._runner.addresses[0][1]
        return self.url

    async def stop(self) -> None:
        for p in list(self.pages):
            await p.ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    # ---- requests -------------------------------------------------------------------

    def _authorised(self, request: web.Request) -> bool:
        given = request.query.get("token") or request.cookies.get(self.cookie) or ""
        return hmac.compare_digest(given.encode(), self.token.encode())

    @web.middleware
    async def _auth(self, request: web.Request, handler):
        if not self._authorised(request):
            return web.Response(status=403, text="403: this viewer needs its access token: "
                                                 "open the URL it printed\n")
        return await handler(request)

    async def _index(self, request: web.Request) -> web.Response:
        r = web.Response(body=self._page, content_type="text/html", charset="utf-8",
                         headers={"Cache-Control": "no-store",
                                  "Content-Security-Policy": "default-src 'self'; "
                                  "script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
                                  "img-src 'self' data: blob:; connect-src 'self'"})
        r.set_cookie(self.cookie, self.token, httponly=True, samesite="Strict")
        return r

    async def _file(self, request: web.Request) -> web.StreamResponse:
        """A file this session exported, if it lies in the scene's folder."""
        name = request.match_info["name"]
        path = self.session.written.get(name)
        folder = self.session.scene_path.parent
        if path is None or not path.resolve().is_relative_to(folder) or not path.is_file():
            raise web.HTTPNotFound(text=f"404: {name} is not a file this viewer exported "
                                        f"into the scene's folder\n")
        return web.FileResponse(path, headers={
            "Content-Disposition": f'attachment; filename="{path.name}"'})

    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1] != request.host:
            raise web.HTTPForbidden(text="403: a page of another origin\n")
        ws = web.WebSocketResponse(heartbeat=30, max_msg_size=MAX_REQUEST_BYTES)
        await ws.prepare(request)
        p = _Page(ws, asyncio.get_running_loop())
        session = self.session
        self.pages.add(p)
        session.add_listener(p)
        p.push(session.state(runs=True))
        p.push_regions(session.ids())
        latest = session.latest
        if latest is not None:
            p.pending = latest
        session.connect()
        sender = asyncio.create_task(p.send_loop())
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    await self._request(p, msg.data)
                elif msg.type == WSMsgType.BINARY:
                    p.push({"type": "error", "seq": None,
                            "message": "requests are JSON text, not binary"})
        finally:
            session.disconnect()
            session.remove_listener(p)
            self.pages.discard(p)
            sender.cancel()
        return ws

    async def _request(self, p: _Page, text: str) -> None:
        """Answer one request: an ack (with what the handler returned) or an error; then,
        for a change, the new state to every page."""
        seq = None
        try:
            try:
                msg = json.loads(text)
            except ValueError as e:
                raise ManylightsError(f"a request is JSON ({e})") from None
            if isinstance(msg, dict):
                seq = msg.get("seq")
                if not (seq is None or (isinstance(seq, int) and not isinstance(seq, bool))):
                    seq = None
                    raise ManylightsError("seq is an integer")
            if isinstance(msg, dict) and msg.get("type") == "layers":
                p.layers = _layers(msg.get("layers"))
                reply = {"layers": sorted(p.layers)}
                if self.session.latest is not None:
                    p._set_frame(self.session.latest)
            else:
                loop = asyncio.get_running_loop()
                reply = await loop.run_in_executor(None, self.session.handle, msg)
            p.push({"type": "ack", "seq": seq, "request": msg["type"], **reply})
        except ManylightsError as e:
            p.push({"type": "error", "seq": seq, "message": str(e)})
            return
        except Exception as e:  # noqa: BLE001 - a bug answers this request, not the server
            import traceback
            traceback.print_exc(file=sys.stderr)
            p.push({"type": "error", "seq": seq,
                    "message": f"{type(e).__name__}: {e} (a bug in manylights)"})
            return
        if msg["type"] in _BROADCAST:
            state, ids = self.session.state(), self.session.ids()
            for other in list(self.pages):
                other.push(state)
                other.push_regions(ids)


def _layers(v) -> set[str]:
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v) \
            or not set(v) <= set(LAYERS):
        raise ManylightsError(f"layers is a list of some of {', '.join(LAYERS)}")
    return set(v) | {"rgb"}


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class ServerThread:
    """A ViewerServer on an event loop of its own thread (tests, benchmarks, notebooks):
    `url` once started; `close()` stops the server and the session."""

    def __init__(self, session: Session, host: str = "127.0.0.1", port: int = 0):
        self.session = session
        self.loop = asyncio.new_event_loop()
        self.server = ViewerServer(session, host, port)
        started = threading.Event()
        self._error = None

        def main():
            asyncio.set_event_loop(self.loop)
            try:
                self.loop.run_until_complete(self.server.start())
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                self._error = e
                started.set()
                return
            started.set()
            self.loop.run_forever()
            self.loop.run_until_complete(self.server.stop())
            self.loop.close()

        self.thread = threading.Thread(target=main, name="manylights-view-server", daemon=True)
        session.start()
        self.thread.start()
        started.wait()
        if self._error is not None:
            session.close()
            raise self._error

    @property
    def url(self) -> str:
        return self.server.url

    @property
    def token(self) -> str:
        return self.server.token

    @property
    def port(self) -> int:
        return self.server.port

    def close(self) -> None:
        if self.loop.is_running():
            self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(30)
        self.session.close()


def serve(session: Session, host: str = "127.0.0.1", port: int = 0,
          open_browser: bool = False, out=sys.stdout) -> int:
    """Serve `session` until Ctrl-C or SIGTERM (the command line's `manylights view`)."""

    async def main():
        server = ViewerServer(session, host, port)
        try:
            url = await server.start()
        except OSError as e:
            raise ManylightsError(f"cannot listen on {host}:{port} ({e.strerror})") from None
        session.start()
        print(f"manylights view: {session.scene_path.name} at\n    {url}\n"
              f"(Ctrl-C to stop)", file=out, flush=True)
        if not is_loopback(host):
            print(f"manylights view: listening on {host}, beyond this machine: anyone with "
                  f"the URL can use it", file=sys.stderr)
        if open_browser:
            import webbrowser
            webbrowser.open(url)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for s in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(s, stop.set)
        try:
            await stop.wait()
        finally:
            await server.stop()

    try:
        asyncio.run(main())
    finally:
        session.close()
    return 0
