"""The HTTP listener in-process: frames only while watched, token, origin check, token file mode."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np
import pytest

from companion.config import StatusConfig, parse_config
from companion.errors import ConfigErrors
from companion.status.view import SafetyWindow, min_clearance_m, min_separation_m
from companion.status.web import StatusWeb, bind_http, load_token

TOKEN = "s3cret-token"


def snapshot() -> dict[str, Any]:
    return {"t_s": 1.0, "vehicles": {"id": [1]}, "obstacles": [], "polygons": [], "fence": [],
            "routes": [], "traffic": []}


async def serve(token: str | None) -> AsyncIterator[tuple[StatusWeb, str]]:
    sock = bind_http("127.0.0.1", 0)
    port = sock.getsockname()[1]
    cfg = StatusConfig(http_listen=f"127.0.0.1:{port}", map_rate_hz=20.0)
    async with StatusWeb(cfg, sock, snapshot, token, None) as web:
        task = asyncio.create_task(web.serve())
        try:
            yield web, f"http://127.0.0.1:{port}"
        finally:
            task.cancel()


@pytest.fixture
async def open_web() -> AsyncIterator[tuple[StatusWeb, str]]:
    async for w in serve(None):
        yield w


@pytest.fixture
async def token_web() -> AsyncIterator[tuple[StatusWeb, str]]:
    async for w in serve(TOKEN):
        yield w


async def test_frames_only_while_someone_watches(open_web: tuple[StatusWeb, str]) -> None:
    web, url = open_web
    async with aiohttp.ClientSession() as s:
        async with s.get(url + "/") as r:
            assert r.status == 200 and "<svg id=\"map\"" in await r.text()
        async with s.get(url + "/static/map.js") as r:
            assert r.status == 200 and "new WebSocket" in await r.text()
        async with s.get(url + "/static/other.js") as r:
            assert r.status == 404
        async with s.get(url + "/metrics") as r:
            assert r.status == 404  # metrics off
        await asyncio.sleep(0.3)
        assert web.feed.frames == 0
        async with s.ws_connect(url + "/ws") as ws:
            msgs = [json.loads((await ws.receive(timeout=5)).data) for _ in range(3)]
            assert msgs[0]["vehicles"]["id"] == [1]
        await asyncio.sleep(0.2)  # the feed notices the viewer left
        left = web.feed.frames
        await asyncio.sleep(0.5)
        assert left >= 3 and web.feed.frames == left


async def test_cross_origin_websocket_refused(open_web: tuple[StatusWeb, str]) -> None:
    _, url = open_web
    async with aiohttp.ClientSession() as s:
        with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
            await s.ws_connect(url + "/ws", headers={"Origin": "http://evil.example"})
        assert exc.value.status == 403


async def test_token_needed_for_data_not_for_the_page(token_web: tuple[StatusWeb, str]) -> None:
    _, url = token_web
    async with aiohttp.ClientSession() as s:
        async with s.get(url + "/") as r:
            assert r.status == 200
        for path in ("/snapshot.json", "/ws"):
            async with s.get(url + path) as r:
                assert r.status == 401
            async with s.get(url + path, params={"token": "wrong"}) as r:
                assert r.status == 401
        async with s.get(url + "/snapshot.json", headers={"Authorization": f"Bearer {TOKEN}"}) as r:
            assert r.status == 200 and (await r.json())["t_s"] == 1.0
        async with s.ws_connect(url + "/ws", params={"token": TOKEN}) as ws:
            assert json.loads((await ws.receive(timeout=5)).data)["t_s"] == 1.0


def test_token_file_must_be_private(tmp_path: Path) -> None:
    p = tmp_path / "token"
    p.write_text(TOKEN + "\n")
    p.chmod(0o644)
    private = r"c.toml: status.token_file: token file .* \(mode 0644\); chmod 0600"
    with pytest.raises(ConfigErrors, match=private):
        load_token(str(p), "c.toml")
    p.chmod(0o600)
    assert load_token(str(p), "c.toml") == TOKEN
    p.write_text("\n")
    with pytest.raises(ConfigErrors, match="token file is empty"):
        load_token(str(p), "c.toml")


VEHICLE = '[[vehicle]]\nsystem_id = 1\ngoal = { east_m = 0.0, north_m = 0.0 }\n'


@pytest.mark.parametrize(("status", "error"), [
    ('http_listen = "8080"',
     'c.toml:2: status.http_listen: expected "HOST:PORT" (port 1-65535), got \'8080\''),
    ('http_listen = "127.0.0.1:0"', "status.http_listen: expected \"HOST:PORT\""),
    ('http_listen = "192.168.1.5:8080"', "c.toml:1: status.token_file: is required when http_listen is "
                                         "not on loopback (192.168.1.5:8080)"),
    ("metrics = true", "c.toml:2: status.metrics: needs http_listen"),
    ("map_rate_hz = 0.0", "c.toml:2: status.map_rate_hz: expected a value >= 0.1, got 0"),
    ("colour = 1", "c.toml:2: status.colour: unknown key"),
])
def test_status_config_errors_are_one_line(status: str, error: str) -> None:
    with pytest.raises(ConfigErrors) as exc:
        parse_config(f"[status]\n{status}\n" + VEHICLE, "c.toml")
    assert any(error in e.one_line() for e in exc.value.errors), [e.one_line() for e in exc.value.errors]


def test_status_config_defaults_and_loopback() -> None:
    cfg = parse_config(VEHICLE, "c.toml")
    assert cfg.status == StatusConfig() and not cfg.status.http_listen and not cfg.status.metrics
    for listen in ("127.0.0.1:8080", "localhost:8080", "[::1]:8080"):
        cfg = parse_config(f'[status]\nhttp_listen = "{listen}"\nmetrics = true\n' + VEHICLE, "c.toml")
        assert cfg.status.host_port[1] == 8080


def test_separation_and_clearance() -> None:
    pos = np.array([[0.0, 0.0], [30.0, 40.0], [100.0, 0.0]])
    assert min_separation_m(pos) == 50.0
    assert min_separation_m(pos[:1]) == float("inf")
    # A big obstacle whose centre is farther than 19 small ones but whose edge is nearest: it is
    # not among the nearest centres checked first and must still be found.
    ang = np.linspace(0.0, 2.0 * np.pi, 19, endpoint=False)
    centers = np.vstack([np.c_[200.0 * np.cos(ang), 200.0 * np.sin(ang)], [[0.0, -450.0]]])
    radii = np.array([1.0] * 19 + [440.0])
    assert min_clearance_m(pos[:1], centers, radii) == pytest.approx(10.0)
    brute = min(float(np.min(np.hypot(*(centers - p).T) - radii)) for p in pos)
    assert min_clearance_m(pos, centers, radii) == pytest.approx(brute)
    assert min_clearance_m(pos, centers[:0], radii[:0]) == float("inf")
    w = SafetyWindow(10.0)
    w.add(0.0, 5.0, 7.0)
    w.add(5.0, 9.0, 3.0)
    assert w.minimum() == (5.0, 3.0)
    w.add(12.0, 8.0, 4.0)  # the first sample is now out of the window
    assert w.minimum() == (8.0, 3.0)
