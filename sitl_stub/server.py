"""The stub's I/O layer: sockets and the real-time clock around the sans-IO vehicles.

It only moves bytes and keeps time: one physics task steps the shared World at the physics
rate against ``loop.time()`` (no drift), ticks every vehicle and sends what they produced;
datagram and TCP callbacks hand received bytes to the vehicles on that link.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import TextIO, cast

import numpy as np
from numpy.typing import NDArray

from companion.config import FaultConfig, StubConfig
from companion.geodesy import EnuFrame
from companion.geometry.shapes import Shapes
from companion.links import Endpoint
from sitl_stub.traffic import TrafficSim, format_traffic_records
from sitl_stub.truth import TruthWriter, format_records
from sitl_stub.vehicle import HANDLED_TARGET_OFFSET, PeerKey, Personality, Vehicle
from sitl_stub.world import World

FloatArray = NDArray[np.float64]

TRUTH_FLUSH_INTERVAL_S = 1.0
MAX_DATAGRAM_BYTES = 1400  # batch a tick's messages per peer, but stay under a typical MTU
TCP_READ_BYTES = 65536


@dataclass(frozen=True)
class VehicleSpec:
    """What the server needs to spawn one vehicle."""

    system_id: int
    start_enu: tuple[float, float, float]
    links: tuple[Endpoint, ...]
    faults: FaultConfig = field(default_factory=FaultConfig)
    signing_key: bytes | None = None
    vehicle_id: int | None = None  # the daemon's key (Config.vehicle_ids); None: the system id

    @property
    def key(self) -> int:
        """The id the truth log files this vehicle under."""
        return self.system_id if self.vehicle_id is None else self.vehicle_id


def split_by_target(data: bytes) -> dict[int, list[bytes]] | None:
    """Whole MAVLink 2 frames of a datagram grouped by target system; None: give it to all.

    Anything that is not a clean run of whole v2 frames each naming one target system (a
    HEARTBEAT, a command for every system) makes the whole datagram go to every vehicle on
    the link: each one's own filter and parser judge it, and a vehicle learns a new peer so.
    """
    out: dict[int, list[bytes]] = {}
    n = len(data)
    pos = 0
    while pos < n:
        if data[pos] != 0xFD or pos + 10 > n:
            return None
        plen = data[pos + 1]
        end = pos + 12 + plen + (13 if data[pos + 2] & 1 else 0)
        if end > n:
            return None
        msgid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
        off = HANDLED_TARGET_OFFSET.get(msgid)
        tgt = data[pos + 10 + off] if off is not None and off < plen else 0
        if tgt == 0:
            return None
        out.setdefault(tgt, []).append(data[pos:end])
        pos = end
    return out


def reply_host(host: str) -> str:
    """Where to send for a daemon listening on ``host`` (0.0.0.0 means this machine)."""
    return "127.0.0.1" if host in ("0.0.0.0", "") else ("::1" if host == "::" else host)


class _UdpLink(asyncio.DatagramProtocol):
    """One UDP socket shared by the vehicles whose link string is the same."""

    def __init__(self, server: StubServer, key: str, fixed_remote: tuple[str, int] | None) -> None:
        self.server = server
        self.key = key
        self.vehicles: list[Vehicle] = []
        self.by_sysid: dict[int, Vehicle] = {}
        self.fixed = fixed_remote is not None
        self.remote: tuple[str, int] | None = fixed_remote
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str | object, int]) -> None:
        if not self.fixed:
            self.remote = (str(addr[0]), int(addr[1]))  # answer whoever spoke last
        now = self.server.loop_time()
        # A daemon flying hundreds of vehicles on one link sends each its own frames: hand
        # every vehicle only its own instead of making all of them scan every datagram.
        routed = split_by_target(data)
        if routed is None:
            targets = self.vehicles
            for v in targets:
                v.receive_bytes(data, now, self.key)
        else:
            targets = []
            for sysid, frames in routed.items():
                tv = self.by_sysid.get(sysid)
                if tv is not None:
                    tv.receive_bytes(b"".join(frames), now, self.key)
                    targets.append(tv)
        self.server.flush(targets)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while nobody listens yet: normal for a simulator, keep going.
        pass

    def send(self, data: bytes) -> None:
        if self.transport is not None and self.remote is not None:
            self.transport.sendto(data, self.remote)


class StubServer:
    """All vehicles of one stub process: ``async with StubServer(...) as s: await s.run(stop)``."""

    def __init__(
        self,
        frame: EnuFrame,
        specs: list[VehicleSpec],
        stub: StubConfig,
        *,
        truth_log: str = "",
        log: TextIO = sys.stderr,
        hazards: tuple[FloatArray, FloatArray, Shapes] | None = None,
        traffic: TrafficSim | None = None,
    ) -> None:
        self.frame = frame
        self.specs = specs
        self.cfg = stub
        self.truth_path = truth_log
        self.log = log
        self.world = World(frame, np.array([s.start_enu for s in specs], dtype=np.float64))
        if hazards is not None:
            self.world.set_hazards(*hazards)
        self.vehicles: list[Vehicle] = []
        self.traffic = traffic if traffic is not None and traffic.k else None
        self._next_adsb_s = 0.0  # stub time of the next ADSB_VEHICLE round
        self._udp: dict[str, _UdpLink] = {}
        self._tcp_servers: list[asyncio.Server] = []
        self._tcp_links: dict[str, list[Vehicle]] = {}
        self._senders: dict[PeerKey, Callable[[bytes], None]] = {}
        self._truth: TruthWriter | None = None
        self._truth_ids = [s.key for s in specs]
        self._start_s = 0.0
        self._conn_ids = 0
        self.ticks = 0
        self.overruns = 0

    def loop_time(self) -> float:
        """The clock every vehicle runs on (monotonic seconds)."""
        return asyncio.get_running_loop().time()

    async def __aenter__(self) -> StubServer:
        loop = asyncio.get_running_loop()
        self._start_s = loop.time()
        wall_offset = time.time() - self._start_s
        personality = Personality(self.cfg.autopilot)
        for i, s in enumerate(self.specs):
            self.vehicles.append(
                Vehicle(s.system_id, self.world, i, self.cfg, s.faults, start_s=self._start_s,
                        personality=personality, signing_key=s.signing_key,
                        wall_clock_offset_s=wall_offset)
            )
        try:
            for v, s in zip(self.vehicles, self.specs, strict=True):
                where = [await self._attach(v, ep) for ep in s.links]
                print(f"vehicle {v.system_id} " + "; ".join(where), file=self.log, flush=True)
            if self.truth_path:
                self._truth = TruthWriter(self.truth_path)
        except BaseException:
            await self._close()
            raise
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self._close()

    async def _close(self) -> None:
        for link in self._udp.values():
            if link.transport is not None:
                link.transport.close()
        for srv in self._tcp_servers:
            srv.close()
        for srv in self._tcp_servers:
            with contextlib.suppress(Exception):
                await srv.wait_closed()
        if self._truth is not None:
            self._truth.close()

    async def _attach(self, v: Vehicle, ep: Endpoint) -> str:
        """Put vehicle ``v`` on link ``ep`` (sharing the socket with others on the same string)."""
        loop = asyncio.get_running_loop()
        key = str(ep)
        if ep.kind in ("udpout", "udpin"):
            link = self._udp.get(key)
            if link is None:
                if ep.kind == "udpout":  # the daemon sends to HOST:PORT, so we listen there
                    new = _UdpLink(self, key, None)
                    local = (ep.host, ep.port)
                else:  # the daemon listens: send to it from an ephemeral port, hear replies there
                    new = _UdpLink(self, key, (reply_host(ep.host), ep.port))
                    local = ("0.0.0.0", 0)
                await loop.create_datagram_endpoint(lambda: new, local_addr=local)
                self._udp[key] = link = new
                self._senders[key] = link.send
            link.vehicles.append(v)
            link.by_sysid[v.system_id] = v
            if link.fixed:
                v.add_peer(key)
                assert link.remote is not None
                return f"sending to udp {link.remote[0]}:{link.remote[1]}"
            return f"listening on udp {ep.host}:{ep.port}"
        if ep.kind == "tcp":  # the daemon connects: we listen
            if key not in self._tcp_links:
                self._tcp_links[key] = []
                srv = await asyncio.start_server(
                    lambda r, w: self._tcp_client(key, r, w), ep.host, ep.port
                )
                self._tcp_servers.append(srv)
            self._tcp_links[key].append(v)
            return f"listening on tcp {ep.host}:{ep.port}"
        raise ValueError(f"sitl-stub cannot serve {ep.kind} links ({ep})")

    async def _tcp_client(
        self, key: str, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        self._conn_ids += 1
        peer: PeerKey = (key, self._conn_ids)
        vehicles = self._tcp_links[key]
        self._senders[peer] = writer.write
        for v in vehicles:
            v.add_peer(peer)
        try:
            while data := await reader.read(TCP_READ_BYTES):
                now = self.loop_time()
                for v in vehicles:
                    v.receive_bytes(data, now, peer)
                self.flush(vehicles)
        except (ConnectionError, OSError):
            pass
        finally:
            for v in vehicles:
                v.remove_peer(peer)
            self._senders.pop(peer, None)
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    def flush(self, vehicles: list[Vehicle]) -> None:
        """Send what ``vehicles`` produced, one datagram per peer where it fits."""
        pending: dict[PeerKey, list[bytes]] = {}
        for v in vehicles:
            for peer, data in v.outgoing():
                pending.setdefault(peer, []).append(data)
        for peer, chunks in pending.items():
            send = self._senders.get(peer)
            if send is None:
                continue
            batch: list[bytes] = []
            size = 0
            for c in chunks:
                if batch and size + len(c) > MAX_DATAGRAM_BYTES:
                    send(b"".join(batch))
                    batch, size = [], 0
                batch.append(c)
                size += len(c)
            if batch:
                send(b"".join(batch))

    def _report_danger(self) -> None:
        """One line per body that is in a danger area now (obstacle, polygon, outside the fence)."""
        for k in np.nonzero(self.world.in_danger)[0]:
            print(f"danger: vehicle {self.specs[int(k)].key} inside an obstacle or outside the fence",
                  file=self.log, flush=True)

    def _write_truth(self, now_s: float) -> None:
        assert self._truth is not None
        lat, lon, alt = self.world.geodetic()
        vs = self.vehicles
        self._truth.write(
            format_records(
                now_s - self._start_s,
                self._truth_ids,
                [v.system_id for v in vs],
                self.world.pos,
                lat,
                lon,
                alt,
                self.world.vel,
                [v.mode_name for v in vs],
                [v.armed for v in vs],
            )
        )

    def _traffic_step(self, now_s: float) -> None:
        """Aircraft into the truth log every step; at ``rate_hz`` what the receivers hear (sent
        on the links that asked, or on every link, as the personality does)."""
        tr = self.traffic
        assert tr is not None
        t = now_s - self._start_s
        if self._truth is not None:
            self._truth.write(format_traffic_records(t, tr.state(t)))
        if t >= self._next_adsb_s:
            self._next_adsb_s = t + 1.0 / tr.rate_hz
            reports = tr.reports(t)
            for v in self.vehicles:
                v.forward_traffic(reports, now_s)

    async def run(self, stop: asyncio.Event) -> None:
        """Run until ``stop`` is set: one TaskGroup holding the physics task."""
        async with asyncio.TaskGroup() as tg:
            physics = tg.create_task(self._physics(), name="physics")
            await stop.wait()
            physics.cancel()

    async def _physics(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.cfg.physics_rate_hz
        next_t = loop.time()
        next_flush = next_t + TRUTH_FLUSH_INTERVAL_S
        vehicles = self.vehicles
        try:
            while True:
                now = loop.time()
                entered = int(self.world.danger_entries.sum())
                self.world.step(now)
                if int(self.world.danger_entries.sum()) != entered:
                    self._report_danger()
                for v in vehicles:
                    v.tick(now)
                if self.traffic is not None:
                    self._traffic_step(now)
                self.flush(vehicles)
                if self._truth is not None:
                    self._write_truth(now)
                    if now >= next_flush:
                        self._truth.flush()
                        next_flush = now + TRUTH_FLUSH_INTERVAL_S
                self.ticks += 1
                next_t += period
                if next_t < loop.time():
                    # Overloaded: skip the missed ticks rather than bunching them up.
                    self.overruns += 1
                    next_t = loop.time() + period
                await asyncio.sleep(max(0.0, next_t - loop.time()))
        finally:
            if self._truth is not None:
                self._truth.flush()
