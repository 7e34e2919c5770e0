"""The daemon's status surfaces: control socket, live map, metrics (named tasks in its TaskGroup).

``StatusService(daemon)`` loads what it needs (token file), ``open()`` binds the sockets
before READY=1 (an HTTP listener that cannot be had is a ServiceError; a control socket that
cannot be had is logged and the daemon flies on without it: it is not needed to fly), and
``start(tg)`` adds the tasks. Everything reads the daemon through ``status_view(now)``,
between ticks.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
from collections.abc import Mapping
from contextlib import AsyncExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.control import ControlServer, Handler, default_socket_path
from companion.errors import ServiceError
from companion.scenario import obstacles_of
from companion.status.view import (
    RATE_SAMPLE_PERIOD_S,
    FleetView,
    SafetyWindow,
    SetpointRate,
    map_snapshot,
    status_result,
)

if TYPE_CHECKING:
    from companion.daemon import Daemon
    from companion.status.web import StatusWeb

log = logging.getLogger("companion.status")

SAFETY_SAMPLE_PERIOD_S = 0.5  # minimum separation / clearance sampled this often (metrics on)
STATUS_TICK_WINDOW = 100  # tick percentiles in the status answer are over this many ticks


class StatusService:
    """Control socket, HTTP listener and their samplers for one Daemon."""

    def __init__(self, daemon: Daemon, env: Mapping[str, str] | None = None) -> None:
        self.daemon = daemon
        cfg = daemon.cfg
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
        self._http_sock: Any = None

    def handlers(self) -> dict[str, Handler]:
        """The control socket's commands: status, and re-tasking (companion.mission.commands)."""
        from companion.mission.commands import retask_handlers

        return {"status": self._status, **retask_handlers(self.daemon)}

    def open(self) -> None:
        """Bind the sockets now, so a listener that cannot be had stops the start."""
        s = self.daemon.cfg.status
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

        d = self.daemon
        s = d.cfg.status
        registry = registry_for(DaemonCollector(d, self.safety, s.safety_window_s, d.now)) \
            if s.metrics else None
        async with AsyncExitStack() as stack:
            self.web = await stack.enter_async_context(
                StatusWeb(s, self._http_sock, self._map, self.token, registry))
            await self.web.serve()

    async def _sample(self) -> None:
        """Setpoint counts every second; separation and clearance when metrics are on."""
        d = self.daemon
        next_rate = 0.0
        while True:
            now = d.now()
            if now >= next_rate:
                next_rate = now + RATE_SAMPLE_PERIOD_S
                self.rates.sample(now, d.setpoints_by_slot)
            if self.safety is not None:
                view = d.status_view(now)
                frame = d.fleet.frame
                if frame is not None and d.cfg.obstacles:
                    obs = obstacles_of(d.cfg, frame)
                    centers, radii = obs.centers, obs.radii
                else:
                    centers, radii = np.zeros((0, 2)), np.zeros(0)
                self.safety.sample(view, centers, radii)
                await asyncio.sleep(SAFETY_SAMPLE_PERIOD_S)
            else:
                await asyncio.sleep(RATE_SAMPLE_PERIOD_S)

    # Answers

    def _view(self) -> FleetView:
        return self.daemon.status_view(self.daemon.now())

    def _status(self, args: Mapping[str, Any]) -> dict[str, Any]:
        d = self.daemon
        view = self._view()
        recent = sorted(list(d.tick_s)[-STATUS_TICK_WINDOW:])
        p50 = recent[len(recent) // 2] if recent else math.nan
        p99 = recent[min(len(recent) - 1, int(len(recent) * 0.99))] if recent else math.nan
        fleet = {
            "pid": os.getpid(), "config": d.cfg.path, "ticks": d.ticks, "overruns": d.overruns,
            "tick_p50_ms": round(p50 * 1e3, 2) if recent else None,
            "tick_p99_ms": round(p99 * 1e3, 2) if recent else None,
            "setpoints_sent": d.setpoints_sent, "status_line": d.status_line(),
        }
        return status_result(view, self.rates.rates_hz(view), fleet)

    def _map(self) -> dict[str, Any]:
        return map_snapshot(self._view())
