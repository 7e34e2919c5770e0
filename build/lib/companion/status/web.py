"""The live map and /metrics over HTTP (aiohttp): one page, one WebSocket feed, one scrape.

``MapFeed`` builds a snapshot only while at least one WebSocket client is connected, encodes
it once and sends it to every client at ``[status] map_rate_hz``; nobody watching costs
nothing. With ``[status] token_file`` (required off loopback) the feed, the snapshot and the
metrics need the token (``Authorization: Bearer TOKEN`` or ``?token=TOKEN``, which the page
passes on to its WebSocket). A WebSocket opened by a page from another origin is refused, so
a web page in the operator's browser cannot read the fleet from a loopback listener.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import socket
import stat
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from prometheus_client.registry import CollectorRegistry

from companion.config import StatusConfig
from companion.errors import ConfigError, ConfigErrors, ServiceError

log = logging.getLogger("companion.status.web")

STATIC_FILES = {"index.html": "text/html", "map.js": "text/javascript", "map.css": "text/css"}
WS_HEARTBEAT_S = 10.0  # ping idle WebSocket clients this often (a dead browser is dropped)
WS_SEND_TIMEOUT_S = 2.0  # a client that cannot take a frame this fast is dropped
MAX_WS_CLIENTS = 8  # live-map viewers at once
TOKEN_MAX_BYTES = 4096
HTTP_SHUTDOWN_S = 1.0  # time given to open requests when the daemon stops
PROTECTED_PATHS = frozenset({"/ws", "/snapshot.json", "/metrics"})  # need the token, if any

Snapshot = Callable[[], dict[str, Any]]


def load_token(path: str, file: str) -> str:
    """The bearer token from ``path``: mode 0600 or stricter, not empty (ConfigErrors if not)."""
    key = "status.token_file"
    p = Path(path)
    try:
        st = p.stat()
        raw = p.read_bytes()[:TOKEN_MAX_BYTES]
    except OSError as exc:
        raise ConfigErrors([ConfigError(file, key, f"cannot read token file: {exc.strerror}")]) from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigErrors([ConfigError(
            file, key, f"token file {path} is readable by others (mode "
            f"{stat.S_IMODE(st.st_mode):04o}); chmod 0600")])
    token = raw.decode("utf-8", "replace").strip()
    if not token:
        raise ConfigErrors([ConfigError(file, key, "token file is empty")])
    return token


def bind_http(host: str, port: int) -> socket.socket:
    """The listening TCP socket of ``[status] http_listen`` (ServiceError if it cannot be had)."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        raise ServiceError(f"status http_listen {host}:{port}: {exc.strerror}") from None
    family, _, _, _, addr = infos[0]
    s = socket.socket(family, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(addr)
        s.listen()
    except OSError as exc:
        s.close()
        raise ServiceError(f"status http_listen {host}:{port}: {exc.strerror}") from None
    s.setblocking(False)
    return s


class MapFeed:
    """The WebSocket clients and the one loop that feeds them while there are any."""

    def __init__(self, snapshot: Snapshot, rate_hz: float) -> None:
        self.snapshot = snapshot
        self.period_s = 1.0 / rate_hz
        self.clients: set[web.WebSocketResponse] = set()
        self.frames = 0  # snapshots built (tests: none while nobody watches)
        self._watched = asyncio.Event()

    def add(self, ws: web.WebSocketResponse) -> None:
        """A new viewer."""
        self.clients.add(ws)
        self._watched.set()

    def remove(self, ws: web.WebSocketResponse) -> None:
        """A viewer left."""
        self.clients.discard(ws)
        if not self.clients:
            self._watched.clear()

    def frame(self) -> str:
        """One snapshot as JSON text."""
        self.frames += 1
        return json.dumps(self.snapshot(), separators=(",", ":"), allow_nan=False)

    async def run(self) -> None:
        """Until cancelled: wait for a viewer, then send a frame every period while watched."""
        loop = asyncio.get_running_loop()
        while True:
            await self._watched.wait()
            t = loop.time()
            text = self.frame()
            for ws in list(self.clients):
                try:
                    async with asyncio.timeout(WS_SEND_TIMEOUT_S):
                        await ws.send_str(text)
                except (TimeoutError, ConnectionError, RuntimeError):
                    self.remove(ws)
                    with contextlib.suppress(Exception):
                        await ws.close()
            await asyncio.sleep(max(0.0, t + self.period_s - loop.time()))


class StatusWeb:
    """``async with StatusWeb(...) as w: await w.serve()``: the HTTP listener's lifetime."""

    def __init__(self, cfg: StatusConfig, sock: socket.socket, snapshot: Snapshot,
                 token: str | None, registry: CollectorRegistry | None) -> None:
        self.cfg = cfg
        self.sock = sock
        self.token = token
        self.registry = registry
        self.feed = MapFeed(snapshot, cfg.map_rate_hz)
        self.app = web.Application(middlewares=[self._auth])
        self.app.router.add_get("/", self._index)
        self.app.router.add_get("/static/{name}", self._static)
        self.app.router.add_get("/snapshot.json", self._snapshot)
        self.app.router.add_get("/ws", self._ws)
        if registry is not None:
            self.app.router.add_get("/metrics", self._metrics)
        self._runner = web.AppRunner(self.app, access_log=None, handle_signals=False,
                                     shutdown_timeout=HTTP_SHUTDOWN_S)

    async def __aenter__(self) -> StatusWeb:
        await self._runner.setup()
        await web.SockSite(self._runner, self.sock).start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        for ws in list(self.feed.clients):
            with contextlib.suppress(Exception):
                await ws.close()
        await self._runner.cleanup()
        self.sock.close()

    async def serve(self) -> None:
        """Feed the map's viewers until cancelled (aiohttp serves the requests)."""
        log.info("status http on %s%s", self.cfg.http_listen,
                 " (metrics at /metrics)" if self.registry is not None else "")
        await self.feed.run()

    # Handlers

    @web.middleware
    async def _auth(self, request: web.Request,
                    handler: Callable[[web.Request], Any]) -> web.StreamResponse:
        # The page and its script hold no fleet data: only the feed, snapshot and metrics need it.
        if self.token is not None and request.path in PROTECTED_PATHS:
            given = request.query.get("token", "")
            header = request.headers.get("Authorization", "")
            if header.startswith("Bearer "):
                given = header[len("Bearer "):]
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                return web.Response(status=401, text="token required\n",
                                    headers={"WWW-Authenticate": "Bearer"})
        resp: web.StreamResponse = await handler(request)
        return resp

    async def _index(self, request: web.Request) -> web.Response:
        return self._file("index.html")

    async def _static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC_FILES:
            raise web.HTTPNotFound()
        return self._file(name)

    def _file(self, name: str) -> web.Response:
        text = resources.files("companion.status").joinpath("static", name).read_text("utf-8")
        return web.Response(text=text, content_type=STATIC_FILES[name],
                            headers={"Cache-Control": "no-store"})

    async def _snapshot(self, request: web.Request) -> web.Response:
        return web.Response(text=self.feed.frame(), content_type="application/json")

    async def _metrics(self, request: web.Request) -> web.Response:
        assert self.registry is not None
        body = generate_latest(self.registry)
        return web.Response(body=body, headers={"Content-Type": CONTENT_TYPE_LATEST})

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            return web.Response(status=403, text="cross-origin WebSocket refused\n")
        if len(self.feed.clients) >= MAX_WS_CLIENTS:
            return web.Response(status=503, text=f"more than {MAX_WS_CLIENTS} viewers\n")
        # No per-message compression: deflating a 1000-vehicle frame costs milliseconds of
        # the loop the control tick runs on; loopback and LAN links carry it as it is.
        ws = web.WebSocketResponse(heartbeat=WS_HEARTBEAT_S, compress=False)
        await ws.prepare(request)
        self.feed.add(ws)
        try:
            async for msg in ws:  # viewers send nothing; read to see pings and the close
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.feed.remove(ws)
        return ws
