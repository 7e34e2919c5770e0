"""A tiny ArduCopter-like vehicle for the daemon's own tests (the real simulator is sitl_stub).

Sans-IO: ``receive(data, now)``, ``outgoing(now)``, ``step(dt)``; plus an asyncio UDP runner.
"""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import GeoPoint
from companion.geodesy import EnuFrame
from sitl_stub.kinematics import PointMassFleet

GUIDED, LOITER = 4, 5
GUID_TIMEOUT_S = 3.0


class FakeCopter:
    """One vehicle: GUIDED/arm/take-off, velocity targets obeyed only in GUIDED and armed."""

    def __init__(self, sysid: int, origin: GeoPoint, start_enu: tuple[float, float, float],
                 *, mode: int = 0, armed: bool = False, rate_hz: float = 10.0) -> None:
        self.sysid = sysid
        self.frame = EnuFrame(origin)
        self.home_alt = origin.alt_m
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.body = PointMassFleet(np.array([start_enu], dtype=np.float64))
        self.mode = mode
        self.armed = armed
        self.cmd = np.zeros(3)
        self.cmd_t = -1e9
        self.takeoff_alt: float | None = None
        self.rate_hz = rate_hz
        self.next_tel = 0.0
        self.next_hb = 0.0
        self.boot_ms = 0
        self.setpoints: list[Any] = []  # every SET_POSITION_TARGET_LOCAL_NED received
        self.commands: list[Any] = []
        self.heartbeats: list[Any] = []
        self.out: list[bytes] = []
        self.now = 0.0
        self.silent = False  # link cut: neither sends nor hears

    def receive(self, data: bytes) -> None:
        """Bytes from the companion."""
        if self.silent:
            return
        for m in self.mav.parse_buffer(data) or []:
            t = m.get_type()
            if t == "SET_POSITION_TARGET_LOCAL_NED":
                self.setpoints.append(m)
                if m.target_system == self.sysid and self.armed and self.mode == GUIDED:
                    self.cmd = np.array([m.vy, m.vx, -m.vz])  # NED -> ENU
                    self.cmd_t = self.now
            elif t == "COMMAND_LONG":
                self.commands.append(m)
                self._command(m)
            elif t == "HEARTBEAT":
                self.heartbeats.append(m)

    def _command(self, m: Any) -> None:
        res = 0
        if m.command == 176:
            self.mode = int(m.param2)
        elif m.command == 400:
            self.armed = m.param1 == 1
        elif m.command == 22:
            if self.armed and self.mode == GUIDED:
                self.takeoff_alt = m.param7
            else:
                res = 4
        elif m.command == 511:
            self.rate_hz = 1e6 / m.param2 if m.param2 > 0 else self.rate_hz
        elif m.command == 21:
            self.mode = 9
        else:
            res = 3
        self.out.append(self.mav.command_ack_encode(m.command, res, 0, 0, m.get_srcSystem(),
                                                    m.get_srcComponent()).pack(self.mav))
        self._next_seq()

    def _next_seq(self) -> None:
        """pack() leaves the sequence number alone; the autopilot counts every frame it sends."""
        self.mav.seq = (self.mav.seq + 1) % 256

    def step(self, dt: float) -> None:
        """Advance the physics (velocity targets expire after GUID_TIMEOUT_S)."""
        self.now += dt
        self.boot_ms = int(self.now * 1000)
        cmd = np.zeros(3)
        if self.takeoff_alt is not None:
            up = self.takeoff_alt - self.body.pos[0, 2]
            cmd[2] = np.clip(up, -1.0, 2.5)
            if abs(up) < 0.3:
                self.takeoff_alt = None
        elif self.mode == GUIDED and self.now - self.cmd_t < GUID_TIMEOUT_S:
            cmd = self.cmd
        if self.mode == 9:
            cmd = np.array([0.0, 0.0, -1.5])
        if not self.armed:
            cmd = np.zeros(3)
        self.body.step(cmd[None, :], dt)
        if self.body.pos[0, 2] < 0:
            self.body.pos[0, 2] = 0.0

    @property
    def pos(self) -> np.ndarray[Any, Any]:
        """ENU position."""
        return np.asarray(self.body.pos[0])

    def outgoing(self) -> list[bytes]:
        """Bytes due now: ACKs, HEARTBEAT at 1 Hz, GLOBAL_POSITION_INT at the asked rate."""
        out, self.out = self.out, []
        if self.silent:
            return []
        mav = self.mav
        if self.now >= self.next_hb:
            self.next_hb = self.now + 1.0
            base = 1 | (128 if self.armed else 0)
            out.append(mav.heartbeat_encode(2, 3, base, self.mode, 4).pack(mav))
            self._next_seq()
        if self.now >= self.next_tel:
            self.next_tel = self.now + 1.0 / self.rate_hz
            p, v = self.body.pos[0], self.body.vel[0]
            lat, lon, alt = self.frame.to_geodetic(p)
            out.append(mav.global_position_int_encode(
                self.boot_ms, int(float(lat) * 1e7), int(float(lon) * 1e7), int(float(alt) * 1000),
                int(p[2] * 1000), int(v[1] * 100), int(v[0] * 100), int(-v[2] * 100), 65535,
            ).pack(mav))
            self._next_seq()
        return out


class UdpFakeCopter(asyncio.DatagramProtocol):
    """Serve one FakeCopter on a UDP port (the daemon's link is ``udpout:127.0.0.1:PORT``)."""

    def __init__(self, copter: FakeCopter) -> None:
        self.c = copter
        self.peer: Any = None
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if self.c.silent:
            return
        self.peer = addr
        self.c.receive(data)

    async def run(self, dt: float = 0.02) -> None:
        """Step physics over the time that really passed, and send telemetry, until cancelled."""
        loop = asyncio.get_running_loop()
        last = loop.time()
        while True:
            # Late wake-ups on a loaded machine must not slow the copter's clock: the daemon
            # and the tests' waits run on the wall clock.
            now = loop.time()
            elapsed, last = now - last, now
            while elapsed > 0.0:
                h = min(dt, elapsed)
                self.c.step(h)
                elapsed -= h
            for b in self.c.outgoing():
                if self.peer is not None and self.transport is not None:
                    self.transport.sendto(b, self.peer)
            await asyncio.sleep(dt)


async def serve(copter: FakeCopter) -> tuple[UdpFakeCopter, int]:
    """Bind a free loopback port for ``copter``; return the protocol and the port."""
    loop = asyncio.get_running_loop()
    proto = UdpFakeCopter(copter)
    transport, _ = await loop.create_datagram_endpoint(lambda: proto, local_addr=("127.0.0.1", 0))
    return proto, transport.get_extra_info("sockname")[1]
