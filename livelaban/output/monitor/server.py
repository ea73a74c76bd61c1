"""The monitor's web server: one page, its static files, ``GET /state`` and a WebSocket, on its own thread.

aiohttp runs on an event loop of its own in a daemon thread. Every ``1 / rate_hz`` seconds it takes the
feed's newest snapshot (if any), renders it once to JSON, keeps it for ``GET /state`` and pushes it to every
page connected to ``/ws``. A page still receiving the previous update is skipped for this one, counted in
``client_dropped``: a slow or stalled browser costs updates, never the loop's time nor the server's memory.
Nothing on the page comes from elsewhere: uPlot (MIT, `static/LICENSE.uPlot`) is served from the package.
"""

from __future__ import annotations

import asyncio
import socket
import threading
from collections.abc import Callable
from pathlib import Path

from aiohttp import WSMsgType, web

from livelaban.errors import ConfigError, LivelabanError
from livelaban.output.monitor.state import StateText

STATIC = Path(__file__).resolve().parent / "static"


def parse_listen(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` as (host, port); the host defaults to 127.0.0.1, port 0 picks a free one."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise ConfigError(f"--monitor: expected [HOST:]PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


class MonitorServer:
    """Serves `feed`'s snapshots on ``http://host:port/``; `start` binds and runs, `stop` ends it.

    The socket is bound in the constructor, so a port in use is a `ConfigError` before the run starts.
    """

    def __init__(self, feed, host: str = "127.0.0.1", port: int = 0, *, rate_hz: float = 5.0,
                 window_s: float = 20.0, log: Callable[[str], None] = lambda message: None) -> None:
        self.feed, self.period_s, self.window_s, self.log = feed, 1.0 / rate_hz, window_s, log
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind((host, port))
            self._sock.listen(16)
        except OSError as exc:
            self._sock.close()
            raise ConfigError(f"--monitor: cannot listen on {host}:{port}: {exc.strerror}") from None
        bound = self._sock.getsockname()
        shown = f"[{bound[0]}]" if family == socket.AF_INET6 else bound[0]
        self.url = f"http://{shown}:{bound[1]}/"
        self.counters = {"updates": 0, "clients": 0, "client_dropped": 0, "state_requests": 0, "render_errors": 0}
        self._encoder = StateText(window_s=window_s)
        self.text = self._encoder.text(None)
        self._clients: set = set()
        self._busy: set = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping: asyncio.Event | None = None
        self._ready = threading.Event()
        self._failed: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="livelaban-monitor", daemon=True)

    def start(self) -> MonitorServer:
        """Run the server's thread; return once it serves (raise `LivelabanError` if it could not start)."""
        self._thread.start()
        self._ready.wait(30.0)
        if self._failed is not None or not self._ready.is_set():
            self._sock.close()
            raise LivelabanError(f"monitor: the server did not start: {self._failed or 'no answer in 30 s'}")
        return self

    def stop(self) -> None:
        """Send the last snapshot, close the pages' sockets and end the thread."""
        if self._thread.is_alive() and self._loop is not None and self._stopping is not None:
            self._loop.call_soon_threadsafe(self._stopping.set)
            self._thread.join(timeout=5.0)
        self._sock.close()

    def _run(self) -> None:
        loop = self._loop = asyncio.new_event_loop()
        try:
            loop.run_until_complete(self._main())
        except Exception as exc:  # noqa: BLE001 — said by start(), or in the log once running
            self._failed = exc
            if self._ready.is_set():
                self.log(f"monitor: the server stopped: {exc!r}")
            self._ready.set()
        finally:
            loop.close()

    async def _main(self) -> None:
        self._stopping = asyncio.Event()
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/state", self._state)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static/", STATIC)
        runner = web.AppRunner(app, access_log=None)
        await runner.setup()
        await web.SockSite(runner, self._sock).start()
        self._ready.set()
        try:
            while not self._stopping.is_set():
                self._update()
                try:
                    await asyncio.wait_for(self._stopping.wait(), self.period_s)
                except TimeoutError:
                    pass
            self._update()
            for ws in list(self._clients):
                await ws.close()
        finally:
            await runner.cleanup()

    def _update(self) -> None:
        snap = self.feed.take()
        if snap is None:
            return
        try:
            self.text = self._encoder.text(snap, monitor=dict(self.counters))
        except (TypeError, ValueError) as exc:  # a value JSON cannot hold: a bug upstream, said once
            self.counters["render_errors"] += 1
            if self.counters["render_errors"] == 1:
                self.log(f"monitor: cannot encode the state: {exc}")
            return
        self.counters["updates"] += 1
        for ws in list(self._clients):
            if ws in self._busy:
                self.counters["client_dropped"] += 1
            else:
                self._busy.add(ws)
                asyncio.ensure_future(self._push(ws, self.text))

    async def _push(self, ws, text: str) -> None:
        try:
            await ws.send_str(text)
        except (ConnectionError, RuntimeError):
            self._clients.discard(ws)  # the page left; its handler ends on the closed socket
        finally:
            self._busy.discard(ws)

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html")

    async def _state(self, request: web.Request) -> web.Response:
        self.counters["state_requests"] += 1
        return web.Response(text=self.text, content_type="application/json")

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        self.counters["clients"] += 1
        self._clients.add(ws)
        self._busy.add(ws)
        await self._push(ws, self.text)  # the page starts from the current state
        try:
            async for msg in ws:  # the page sends nothing; this waits for it to leave
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self._clients.discard(ws)
        return ws
