"""MAVLink links: ``LinkCore`` (sans-IO routing and codecs) and ``Link`` (asyncio, moves bytes).

One ``MavlinkPeer`` (parser, sequence numbers, signing) per stream, and per remote address
for UDP. Several vehicles may share a link; replies go to the address a system id was last
heard from. TCP and serial reconnect with a capped, jittered backoff.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import random
import socket
from collections.abc import Callable
from typing import Any, Concatenate, ParamSpec

import numpy as np
from numpy.typing import NDArray

from companion import mavlink as mc
from companion.errors import LinkError
from companion.links import Endpoint, parse_connection_string

log = logging.getLogger(__name__)

RECONNECT_MIN_S = 0.5
RECONNECT_MAX_S = 10.0
RECONNECT_JITTER = 0.25  # +-25 % so a fleet of daemons does not reconnect in lock-step
CONNECT_TIMEOUT_S = 5.0
READ_CHUNK_BYTES = 65536
WRITE_BUFFER_CAP_BYTES = 256 * 1024  # a stuck TCP peer: drop frames rather than grow
# Kernel receive buffer asked for on UDP links: a burst of 100 PX4 vehicles at full stream is
# ~35,000 frames/s; Linux's default (rmem_default, ~208 KiB) holds a few ms of that. Linux caps
# the request at net.core.rmem_max; a smaller grant is logged once.
UDP_RECV_BUFFER_BYTES = 4 * 1024 * 1024
MAX_UDP_PEERS = 4096  # per udpin link: a flood of spoofed sources cannot grow us past this
# Input protection (mavlink-facts.md, "Stream load"). No MAVLink datagram needs more than a few
# frames: PX4 and ArduPilot send one frame or a handful per datagram, our stub at most
# MAX_DATAGRAM_BYTES. A larger datagram on a datagram link is dropped whole, unread.
MAX_INGRESS_DATAGRAM_BYTES = 4096
# What remains is a guard on CPU time, counted in the frames that get decoded (CRC check,
# decode, plausibility): frames of ids the daemon does not use are dropped on their header
# and cost nothing here, so a real autopilot's full stream (PX4 onboard: ~400 frames/s, of
# which ~55/s are wanted) never touches it. 2000 decoded frames/s is about 1 % of a core
# (~5 us a frame) and 35x what PX4 sends of them.
DECODED_FRAMES_PER_VEHICLE_S = 2000.0
INGRESS_BURST_S = 1.0  # bucket depth, in seconds of budget
# A system id stays with the sender it was first heard from until that sender is silent this
# long (a vehicle that rebooted may come back from another port).
ROUTE_TAKEOVER_S = 5.0
# Frames queued for one peer in the same tick go out together, up to this many bytes a write
# (under a typical 1500-byte MTU): a fleet on one link costs tens of sendto calls, not one per
# vehicle. Autopilots, routers and pymavlink parse a datagram as a byte stream of frames.
MAX_DATAGRAM_BYTES = 1400

P = ParamSpec("P")
PeerFactory = Callable[[], mc.MavlinkPeer]
Encoder = Callable[[mc.MavlinkPeer], bytes]


def backoff_delays(
    rng: random.Random, lo: float = RECONNECT_MIN_S, hi: float = RECONNECT_MAX_S
) -> Any:
    """Yield capped, jittered exponential delays: lo, 2lo, ... hi (each +-RECONNECT_JITTER)."""
    d = lo
    while True:
        yield d * (1.0 + rng.uniform(-RECONNECT_JITTER, RECONNECT_JITTER))
        d = min(d * 2.0, hi)


class LinkCore:
    """Sans-IO half of one link: a codec per peer, routes by system id, an outbox of datagrams.

    Peers are opaque keys chosen by the I/O layer (a remote address, or None for a stream).
    Nothing here touches a socket or a clock: ``receive`` is given the time, and ``send`` and
    ``broadcast`` queue ``(key, bytes)`` that the owner takes with ``take`` and writes.
    """

    def __init__(self, text: str, peer_factory: PeerFactory, n_vehicles: int = 1) -> None:
        try:
            self.endpoint: Endpoint = parse_connection_string(text)
        except ValueError as exc:
            raise LinkError(text, str(exc)) from None
        self.name = str(self.endpoint)
        self._factory = peer_factory
        self.counters = mc.LinkCounters()  # totals over every peer this link ever had
        # Streams can only be written while connected (the I/O layer keeps this); datagram
        # links always have their configured peer.
        self.connected = self.endpoint.kind in ("udpin", "udpout")
        self._peers: dict[Any, mc.MavlinkPeer] = {}  # key: remote address, or None (stream)
        self._route: dict[int, Any] = {}  # system id -> peer key
        self._heard: dict[Any, float] = {}  # peer key -> last time it delivered an event
        self._budget_rate = DECODED_FRAMES_PER_VEHICLE_S * max(1, n_vehicles)
        self._bucket: dict[Any, tuple[float, float]] = {}  # peer key -> (tokens, time)
        self._datagrams = self.endpoint.kind in ("udpin", "udpout")
        self.ingress_dropped = 0  # datagrams / chunks over the decode budget, not parsed
        self.outbox: list[tuple[Any, bytes]] = []

    # Receiving

    def _peer(self, key: Any) -> mc.MavlinkPeer | None:
        p = self._peers.get(key)
        if p is None:
            if len(self._peers) >= MAX_UDP_PEERS:
                return None
            p = self._factory()
            p.counters = self.counters
            p.splitter.counters = self.counters
            self._peers[key] = p
        return p

    def _admit(self, key: Any, now: float) -> bool:
        """Token bucket per sender, in decoded frames: False (drop, counted) once it is spent."""
        rate = self._budget_rate
        tokens, t = self._bucket.get(key, (rate * INGRESS_BURST_S, now))
        tokens = min(rate * INGRESS_BURST_S, tokens + (now - t) * rate)
        self._bucket[key] = (tokens, now)
        if tokens <= 0.0:
            self.ingress_dropped += 1
            return False
        return True

    def _charge(self, key: Any, frames: int) -> None:
        """Take the frames a datagram cost from its sender's bucket (it may go below zero once)."""
        if frames:
            tokens, t = self._bucket[key]
            self._bucket[key] = (tokens - frames, t)

    def receive(self, data: bytes, key: Any, now: float) -> list[mc.Event]:
        """Decode bytes from peer ``key`` at ``now`` (s); a system id stays with its first sender."""
        if self._datagrams and len(data) > MAX_INGRESS_DATAGRAM_BYTES:
            self.counters.rejected["oversized_datagram"] += 1
            return []
        peer = self._peer(key)
        if peer is None:
            return []
        if not self._admit(key, now):
            return []
        before = self.counters.wanted
        events = peer.receive(data, datagram=self._datagrams)
        self._charge(key, self.counters.wanted - before)
        if not events:
            return []
        route = self._route
        heard = self._heard
        kept = []
        for ev in events:
            owner = route.get(ev.sysid, key)
            if owner != key and now - heard.get(owner, -math.inf) < ROUTE_TAKEOVER_S:
                # Somebody else claims a system id we hear from another sender: refuse.
                self.counters.decoded -= 1  # counted as a rejection instead
                self.counters.rejected["sysid_conflict"] += 1
                continue
            route[ev.sysid] = key
            kept.append(ev)
        if kept:
            heard[key] = now
        return kept

    # Sending

    def systems(self) -> list[int]:
        """System ids heard on this link."""
        return list(self._route)

    def send(self, sysid: int, encode: Callable[Concatenate[mc.MavlinkPeer, P], bytes],
             *args: P.args, **kwargs: P.kwargs) -> bool:
        """Queue ``encode(peer, *args)`` by the peer that reaches ``sysid``; False if none now."""
        key = self._route.get(sysid, _NO_PEER)
        if key is _NO_PEER:
            key = self._default_key()
            if key is _NO_PEER:
                return False
        peer = self._peer(key)
        if peer is None:
            return False
        self.outbox.append((key, encode(peer, *args, **kwargs)))
        return True

    def send_setpoints(self, target_system: NDArray[np.int64], target_component: NDArray[np.int64],
                       time_boot_ms: int, vel_ned_mps: NDArray[np.float64],
                       yaw_rad: NDArray[np.float64]) -> NDArray[np.bool_]:
        """One velocity setpoint per row, each by the peer that reaches its system id.

        Returns which rows were queued (False: no peer reaches that system id now). A peer's
        frames go out in datagrams of whole frames, each at most MAX_DATAGRAM_BYTES.
        """
        route = self._route
        default = self._default_key()
        keys = [route.get(sysid, default) for sysid in target_system.tolist()]
        groups: dict[Any, Any] = {key: [] for key in keys}
        if len(groups) == 1:  # the usual case: one peer (socket, port) for the whole link
            groups[keys[0]] = np.arange(len(keys))
        else:
            for j, key in enumerate(keys):
                groups[key].append(j)
        groups.pop(_NO_PEER, None)
        sent = np.zeros(target_system.shape[0], dtype=bool)
        for key, rows in groups.items():
            peer = self._peer(key)
            if peer is None:
                continue
            r = np.asarray(rows, dtype=np.int64)
            blob = peer.velocity_setpoints(target_system[r], target_component[r], time_boot_ms,
                                           vel_ned_mps[r], yaw_rad[r])
            size = len(blob) // len(rows)  # every frame of a batch has the same length
            step = max(1, MAX_DATAGRAM_BYTES // size) * size
            self.outbox += [(key, blob[i:i + step]) for i in range(0, len(blob), step)]
            sent[r] = True
        return sent

    def broadcast(self, encode: Encoder) -> None:
        """Queue for every peer (our HEARTBEAT); udpout and streams always have one."""
        keys = set(self._peers)
        d = self._default_key()
        if d is not _NO_PEER:
            keys.add(d)
        for key in keys:
            peer = self._peer(key)
            if peer is not None:
                self.outbox.append((key, encode(peer)))

    def set_time(self, unix_s: float) -> None:
        """Pass the wall clock to every peer (signing timestamps)."""
        for p in self._peers.values():
            p.set_time(unix_s)

    def take(self) -> list[tuple[Any, bytes]]:
        """Empty the outbox: ``(peer key, bytes)`` oldest first, a peer's run of frames joined."""
        out, self.outbox = self.outbox, []
        if len(out) < 2:
            return out
        merged: list[tuple[Any, bytes]] = []
        key, parts, size = out[0][0], [out[0][1]], len(out[0][1])
        for k, data in out[1:]:
            if k == key and size + len(data) <= MAX_DATAGRAM_BYTES:
                parts.append(data)
                size += len(data)
                continue
            merged.append((key, b"".join(parts)))
            key, parts, size = k, [data], len(data)
        merged.append((key, b"".join(parts)))
        return merged

    def _default_key(self) -> Any:
        k = self.endpoint.kind
        if k == "udpout":
            return (self.endpoint.host, self.endpoint.port)
        if k in ("tcp", "serial", "tcpin"):
            return None if self.connected else _NO_PEER
        return _NO_PEER


RawSink = Callable[["Link", Any, bytes], None]


class Link(LinkCore):
    """One configured connection string over asyncio; ``run`` keeps it open until cancelled.

    Received bytes go to ``sink(link, peer key, bytes)`` undecoded (the owner's sans-IO core
    decodes them with this link's codecs); ``write`` puts bytes on the wire.
    """

    def __init__(self, text: str, sink: RawSink, peer_factory: PeerFactory,
                 n_vehicles: int = 1) -> None:
        super().__init__(text, peer_factory, n_vehicles)
        self._sink = sink
        self.connected = False
        self.started = asyncio.Event()  # set once the first open attempt has been made
        self.dropped_writes = 0
        self._udp: asyncio.DatagramTransport | None = None
        self._writer: asyncio.StreamWriter | Any = None
        self._rng = random.Random()

    def received(self, data: bytes, key: Any) -> None:
        self._sink(self, key, data)

    def write(self, data: bytes, key: Any) -> bool:
        """Put ``data`` on the wire to peer ``key``; False if it could not be written now."""
        if self._udp is not None:
            if self.endpoint.kind == "udpout":
                self._udp.sendto(data)
            else:
                self._udp.sendto(data, key)
            return True
        w = self._writer
        if w is None or not self.connected:
            return False
        if w.transport.get_write_buffer_size() > WRITE_BUFFER_CAP_BYTES:
            self.dropped_writes += 1
            return False
        w.write(data)
        return True

    # Lifecycle

    async def run(self) -> None:
        """Open the link and keep it open (reconnecting streams) until cancelled."""
        kind = self.endpoint.kind
        if kind in ("udpin", "udpout"):
            await self._run_udp()
        elif kind == "tcp":
            await self._run_stream(self._open_tcp)
        elif kind == "serial":
            await self._run_stream(self._open_serial)
        else:
            raise LinkError(self.name, f"{kind} links are not supported by the daemon")

    async def _run_udp(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        proto = _Udp(self)
        try:
            if ep.kind == "udpin":
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: proto, local_addr=(ep.host, ep.port))
            else:
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: proto, remote_addr=(ep.host, ep.port))
        except OSError as exc:
            raise LinkError(self.name, f"cannot open: {exc.strerror or exc}") from None
        self._udp = transport
        self._grow_receive_buffer(transport)
        self.connected = True
        self.started.set()
        log.info("link %s open", self.name)
        try:
            await asyncio.Future()  # until cancelled
        finally:
            transport.close()
            self._udp = None
            self.connected = False

    def _grow_receive_buffer(self, transport: asyncio.DatagramTransport) -> None:
        """Ask for UDP_RECV_BUFFER_BYTES of kernel receive buffer; log a smaller grant once."""
        sock = transport.get_extra_info("socket")
        if sock is None:
            return
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECV_BUFFER_BYTES)
            got = int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
        except OSError as exc:
            log.info("link %s: receive buffer left as it is (%s)", self.name, exc.strerror or exc)
            return
        # Linux reports twice what it grants (bookkeeping included): compare like with like.
        if got < UDP_RECV_BUFFER_BYTES:
            log.info("link %s: kernel receive buffer %d KiB of the %d KiB asked for "
                     "(raise net.core.rmem_max for large fleets on one link)", self.name,
                     got // 1024, UDP_RECV_BUFFER_BYTES // 1024)

    async def _open_tcp(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        return await asyncio.open_connection(self.endpoint.host, self.endpoint.port)

    async def _open_serial(self) -> tuple[asyncio.StreamReader, Any]:
        import serial_asyncio  # only serial links need it: imported late

        reader, writer = await serial_asyncio.open_serial_connection(
            url=self.endpoint.device, baudrate=self.endpoint.baud)
        return reader, writer

    async def _run_stream(self, opener: Callable[[], Any]) -> None:
        delays = backoff_delays(self._rng)
        while True:
            try:
                async with asyncio.timeout(CONNECT_TIMEOUT_S):
                    reader, writer = await opener()
            except (OSError, TimeoutError) as exc:
                self.started.set()
                delay = next(delays)
                log.warning("link %s: cannot connect (%s); retrying in %.1f s",
                            self.name, exc or "timeout", delay)
                await asyncio.sleep(delay)
                continue
            except Exception as exc:  # e.g. serial.SerialException (not an OSError)
                self.started.set()
                delay = next(delays)
                log.warning("link %s: cannot open (%s); retrying in %.1f s", self.name, exc, delay)
                await asyncio.sleep(delay)
                continue
            self._peers.pop(None, None)  # fresh parser for a fresh stream
            self._writer = writer
            self.connected = True
            self.started.set()
            delays = backoff_delays(self._rng)
            log.info("link %s connected", self.name)
            try:
                while True:
                    data = await reader.read(READ_CHUNK_BYTES)
                    if not data:
                        break
                    self.received(data, None)
            except OSError as exc:
                log.warning("link %s: %s", self.name, exc)
            finally:
                self.connected = False
                self._writer = None
                writer.close()
                with contextlib.suppress(Exception):
                    await writer.wait_closed()
            delay = next(delays)
            log.warning("link %s closed; reconnecting in %.1f s", self.name, delay)
            await asyncio.sleep(delay)


class _NoPeer:
    """Marker: nobody to send to yet."""


_NO_PEER = _NoPeer()


class _Udp(asyncio.DatagramProtocol):
    """Datagrams in; per-address parsers live in the Link."""

    def __init__(self, link: Link) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        ep = self.link.endpoint
        # udpout has exactly one peer (the configured address), whatever source port it uses.
        self.link.received(data, (ep.host, ep.port) if ep.kind == "udpout" else addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the vehicle is not up yet: normal, keep sending.
        log.debug("link %s: %s", self.link.name, exc)
