"""The daemon's status surfaces: control socket, live map, metrics (named tasks in its TaskGroup).

``StatusService(view, clock, commands)`` loads what it needs (token file), ``open()`` binds
the sockets before READY=1 (an HTTP listener that cannot be had is a ServiceError; a control
socket that cannot be had is logged and the daemon flies on without it: it is not needed to
fly), and ``start(tg)`` adds the tasks. Everything reads the core through its read-only
views (companion.ports.CoreView), between ticks; the control socket's other commands
(re-tasking) are given, already bound to their port.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import socket
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.control import ControlServer, Handler, default_socket_path
from companion.errors import ServiceError
from companion.ports import CoreView
from companion.status.view import (
    RATE_SAMPLE_PERIOD_S,
    FleetView,
    SafetyWindow,
    SetpointRate,
    fleet_view,
    map_snapshot,
    obstacle_geometry,
    status_result,
)

if TYPE_CHECKING:
    from companion.status.web import StatusWeb

log = logging.getLogger("companion.status")

SAFETY_SAMPLE_PERIOD_S = 0.5  # minimum separation / clearance sampled this often (metrics on)
STATUS_TICK_WINDOW = 100  # tick percentiles in the status answer are over this many ticks


class StatusService:
    """Control socket, HTTP listener and their samplers for one running core."""

    def __init__(self, core: CoreView, clock: Callable[[], float],
                 commands: Mapping[str, Handler] | None = None,
                 env: Mapping[str, str] | None = None) -> None:
        self.core = core
        self.now = clock
        self.commands = dict(commands or {})
        cfg = core.cfg
        self.socket_path = Path(cfg.daemon.control_socket) if cfg.daemon.control_socket \
            else default_socket_path(env)
        self.rates = SetpointRate()
        s = cfg.status
        self.safety = SafetyWindow(s.safety_window_s) if s.metrics else None
        self.token: str | None = None
        if s.http_listen and s.token_file:
            # aiohttp and prometheus_client load only with a listener: they cost start-up time.
            from companion.status.web import load_token
            self.token = load_token(s.token_file, cfg.path)
        self.control: ControlServer | None = None
        self.web: StatusWeb | None = None
        self._http_sock: socket.socket | None = None

    def handlers(self) -> dict[str, Handler]:
        """The control socket's commands: status, and those given (re-tasking)."""
        return {"status": self._status, **self.commands}

    def open(self) -> None:
        """Bind the sockets now, so a listener that cannot be had stops the start."""
        s = self.core.cfg.status
        if s.http_listen:  # first: when it fails, no socket file is left behind
            from companion.status.web import bind_http
            host, port = s.host_port
            self._http_sock = bind_http(host, port)
        try:
            server = ControlServer(self.socket_path, self.handlers())
            server.bind()
            self.control = server
        except ServiceError as exc:
            log.warning("%s: `companion status` cannot reach this daemon "
                        "(set [daemon] control_socket)", exc)

    def start(self, tg: asyncio.TaskGroup) -> None:
        """Add the named tasks to the daemon's TaskGroup."""
        if self.control is not None:
            tg.create_task(self._serve_control(self.control), name="control socket")
        if self._http_sock is not None:
            tg.create_task(self._serve_http(), name="status http")
        tg.create_task(self._sample(), name="status sampler")

    # Tasks

    async def _serve_control(self, server: ControlServer) -> None:
        async with server:
            await server.serve()

    async def _serve_http(self) -> None:
        from companion.status.metrics import DaemonCollector, registry_for
        from companion.status.web import StatusWeb

        d = self.core
        s = d.cfg.status
        registry = registry_for(DaemonCollector(d, self.safety, s.safety_window_s, self.now)) \
            if s.metrics else None
        assert self._http_sock is not None
        async with StatusWeb(s, self._http_sock, self._map, self.token, registry) as web:
            self.web = web
            await web.serve()

    async def _sample(self) -> None:
        """Setpoint counts every second; separation and clearance when metrics are on."""
        d = self.core
        next_rate = 0.0
        while True:
            now = self.now()
            if now >= next_rate:
                next_rate = now + RATE_SAMPLE_PERIOD_S
                self.rates.sample(now, d.setpoints_by_slot)
            if self.safety is not None:
                _, centers, radii = obstacle_geometry(d.cfg, d.frame)
                self.safety.sample(fleet_view(d, now), centers, radii)
                await asyncio.sleep(SAFETY_SAMPLE_PERIOD_S)
            else:
                await asyncio.sleep(RATE_SAMPLE_PERIOD_S)

    # Answers

    def _view(self) -> FleetView:
        return fleet_view(self.core, self.now())

    def _status(self, args: Mapping[str, Any]) -> dict[str, Any]:
        d = self.core
        view = self._view()
        c = d.counters(view.t_s)
        ring = c.tick_s  # up to 100,000 entries: take the newest without copying the rest
        recent = sorted(ring[-k] for k in range(min(STATUS_TICK_WINDOW, len(ring)), 0, -1))
        p50 = recent[len(recent) // 2] if recent else math.nan
        p99 = recent[min(len(recent) - 1, int(len(recent) * 0.99))] if recent else math.nan
        fleet = {
            "pid": os.getpid(), "config": d.cfg.path, "ticks": c.ticks, "overruns": c.overruns,
            "tick_p50_ms": round(p50 * 1e3, 2) if recent else None,
            "tick_p99_ms": round(p99 * 1e3, 2) if recent else None,
            "setpoints_sent": c.setpoints_sent, "status_line": d.status_line(),
        }
        return status_result(view, self.rates.rates_hz(view), fleet)

    def _map(self) -> dict[str, Any]:
        return map_snapshot(self._view())
