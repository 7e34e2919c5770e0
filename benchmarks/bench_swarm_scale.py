"""Swarm mode at airspace scale: spatially sharded state over one broker and two bridged brokers.

N aircraft at a fixed density (one per SPACING_M square) each circle their own point of a
grid centred on the shared origin, ORBIT_M in radius, half of them clockwise, crossing cell
edges all the time. Publisher processes send every aircraft's real state payload (encoded
once by ``encode_state`` and stamped at send time), over TLS with a password and the ACL, on
the topic of the cell it is in. A sample of real subscriber companions (``SwarmNode``: the
real ``SwarmClient`` with its cell subscriptions, validator and neighbour table) fly among
them, ticking ``plan_input`` as the daemon does. With two brokers the area is split at
east = 0: each aircraft talks to the broker of its side, and the brokers are joined by the
bridge ``companion.swarm.bridge`` generates (TLS, password, ACL).

Two cores cannot carry 10 000 aircraft at 10 Hz, so every N runs at one lower rate R
(``--rate-hz``, the same for every N) with time slowed by 10 / R: aircraft fly 1 m per state
as at 10 m/s and 10 Hz, and the companions' speeds, ``state_stale_s`` and ``brake_after_s``
are scaled alike, so the geometry of cells, views and staleness is that of a 10 Hz swarm.

Per N it prints: state messages/s into each sampled companion, the broker's outbound
messages/s for N companions (N x the measured per-companion inbound; without cells it would
be N x N x R), latency (stamp at send to receipt; one clock), loss (states of aircraft inside
a companion's view square that did not arrive), and missed neighbours: pairs within
r_u + s of each other at a check instant whose state was not fresh in the companion's table.

Run: ``nice -n 19 .venv/bin/python -m benchmarks.bench_swarm_scale [--sizes 100,1000,10000]
[--brokers 1,2] [--rate-hz 0.1] [--periods 12] [--json]``
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import math
import multiprocessing as mp
import os
import platform
import secrets
import socket
import ssl
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import paho.mqtt.client as mqtt
from numpy.typing import NDArray
from paho.mqtt.enums import CallbackAPIVersion

from companion.apf.data import FleetInput
from companion.config import GeoPoint, parse_config
from companion.geodesy import EnuFrame
from companion.swarm.bridge import edge_for
from companion.swarm.cells import CellGrid, view_m
from companion.swarm.codec import VehicleState, encode_state
from companion.swarm.node import SwarmNode
from companion.swarm.security import swarm_settings
from tests.mosquitto_fixture import HOST, TOPICS, Mosquitto, bridged_pair, make_pki, wait_bridged

FloatArray = NDArray[np.float64]

ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
SPACING_M = 100.0  # one aircraft per hectare at every N
ORBIT_M = 40.0  # each aircraft circles its grid point
STEP_M = 1.0  # flown per state: 10 m/s at 10 Hz, at every rate (time is slowed)
REAL_RATE_HZ = 10.0
ALT_UP_M = 20.0
CELL_M = 200.0
ID_TILE = 15  # system ids repeat every 15 x 15 grid points (1.5 km): farther than any view
SAMPLES = 8  # subscriber companions
BORDER_M = 600.0  # samples stay this far inside the swarm: their cells are full at every N
PUBLISHERS = 2  # publisher processes
PER_SLOT = 20  # publishes per slot: a period is cut into N / PER_SLOT slots (at least 20)
CHECKS_PER_PERIOD = 4  # companion ticks (follow, prune, missed-neighbour check) per state period
WARMUP_PERIODS = 3  # not judged: connections, first subscriptions, first states
SETTLE_S = 3.0  # companions listen this long after the last publish
START_DELAY_S = 1.0  # once all are connected, every process starts on one instant this far ahead
LOSS_MARGIN_M = 5.0  # states expected from inside the view square shrunk by this
SENSING_M = 115.0  # r_u + s of the default planner: a pair this close must know each other
MARKERS = (1111111111111, 22222222, -33.12345678, 133.87654321, 1.234, -2.345, 4444.444)


@dataclass(frozen=True)
class Swarm:
    """The aircraft of one run: grid centres, phases, directions, ids (deterministic)."""

    n: int
    rate_hz: float

    @property
    def side(self) -> int:
        return math.ceil(math.sqrt(self.n))

    def layout(self) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int64]]:
        """(centres (n, 2), phases, direction +-1, sysids)."""
        return self._layout

    @functools.cached_property
    def _layout(self) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int64]]:
        i = np.arange(self.n)
        gx, gy = i % self.side, i // self.side
        half = self.side * SPACING_M / 2.0
        centres = np.stack([(gx + 0.5) * SPACING_M - half + 3.0,
                            (gy + 0.5) * SPACING_M - half + 7.0], axis=1)
        rng = np.random.default_rng(self.n)
        phase = rng.uniform(0.0, 2.0 * math.pi, self.n)
        sign = np.where(rng.random(self.n) < 0.5, -1.0, 1.0)
        sysid = (1 + gx % ID_TILE + ID_TILE * (gy % ID_TILE)).astype(np.int64)
        return centres, phase, sign, sysid

    @property
    def speed_mps(self) -> float:
        return STEP_M * self.rate_hz

    @property
    def omega(self) -> float:
        return self.speed_mps / ORBIT_M

    def positions(self, t: float | FloatArray, rows: NDArray[np.int64] | None = None) -> FloatArray:
        """ENU (east, north) of aircraft ``rows`` at time(s) ``t`` (s since the start)."""
        c, ph, sg, _ = self.layout()
        if rows is not None:
            c, ph, sg = c[rows], ph[rows], sg[rows]
        a = ph + sg * self.omega * np.asarray(t, dtype=np.float64)
        return np.stack([c[:, 0] + ORBIT_M * np.cos(a), c[:, 1] + ORBIT_M * np.sin(a)], axis=-1)

    def velocities(self, t: float, rows: NDArray[np.int64]) -> FloatArray:
        _, ph, sg, _ = self.layout()
        a = ph[rows] + sg[rows] * self.omega * t
        v = ORBIT_M * self.omega * sg[rows]
        return np.stack([-v * np.sin(a), v * np.cos(a)], axis=-1)

    @property
    def slots(self) -> int:
        """Each period's publishes are spread evenly over this many slots (no bursts)."""
        return max(20, math.ceil(self.n / PER_SLOT))

    def slot_of(self) -> NDArray[np.int64]:
        return (np.arange(self.n) * self.slots) // max(self.n, 1)

    def publish_time(self, i: NDArray[np.int64], m: int | NDArray[np.int64]) -> FloatArray:
        """Seconds since the start at which aircraft i sends its state m (seq m + 1)."""
        out: FloatArray = (np.asarray(m) + self.slot_of()[i] / self.slots) / self.rate_hz
        return out


def region_of(centres: FloatArray, brokers: int) -> NDArray[np.int64]:
    """Broker index of each aircraft: 0 (west of east = 0) or 1."""
    if brokers == 1:
        return np.zeros(centres.shape[0], dtype=np.int64)
    return (centres[:, 0] >= 0.0).astype(np.int64)


def samples(sw: Swarm) -> list[int]:
    """Rows of the sampled companions: four along the edge east = 0 (where two brokers meet),
    four towards the corners, all at least BORDER_M inside the swarm so that every cell they
    hear is full at every N (at N = 100 that is the middle of the swarm)."""
    c, _, _, sid = sw.layout()
    inner = max(0.0, sw.side * SPACING_M / 2.0 - BORDER_M)
    targets = [(0.0, f * inner) for f in (-0.6, -0.2, 0.2, 0.6)] + \
        [(fx * inner, fy * inner) for fx, fy in ((-0.6, -0.6), (0.6, 0.6), (-0.6, 0.6), (0.6, -0.6))]
    picks: list[int] = []
    for tx, ty in targets[:SAMPLES]:
        for r in np.argsort(np.hypot(c[:, 0] - tx, c[:, 1] - ty)):
            if int(r) not in picks and all(sid[r] != sid[p] for p in picks):
                picks.append(int(r))
                break
    return picks


# -- the payload: encode_state's own bytes, stamped at send time ---------------------------


def template(sysid: int, goal: GeoPoint) -> bytes:
    """encode_state of a marker state with its changing values replaced by %s."""
    ms, seq, lat, lon, vn, ve, tr = MARKERS
    raw = encode_state(VehicleState(sysid, ms, seq, lat, lon, ORIGIN.alt_m + ALT_UP_M,
                                    (vn, ve, 0.0), tr, goal, "flying"))
    for marker in MARKERS:
        text = repr(marker).encode()
        assert raw.count(text) == 1, marker
        raw = raw.replace(text, b"%s")
    return raw


def stamp(tpl: bytes, utc_ms: int, seq: int, lat: float, lon: float, vn: float, ve: float,
          travelled: float) -> bytes:
    """The bytes encode_state gives for these values (same rounding, same float repr)."""
    return tpl % (str(utc_ms).encode(), str(seq).encode(), repr(round(lat, 8)).encode(),
                  repr(round(lon, 8)).encode(), repr(round(vn, 3)).encode(),
                  repr(round(ve, 3)).encode(), repr(round(travelled, 3)).encode())


def _check_stamp() -> None:
    goal = GeoPoint(47.4, 8.55, 510.0)
    tpl = template(7, goal)
    for k in range(50):
        lat, lon = 47.39 + k * 1.3e-5, 8.54 - k * 7.7e-6
        ref = encode_state(VehicleState(7, 1_734_000_000_000 + k, k + 1, lat, lon,
                                        ORIGIN.alt_m + ALT_UP_M, (0.1 * k, -0.07 * k, 0.0),
                                        1.5 * k, goal, "flying"))
        assert stamp(tpl, 1_734_000_000_000 + k, k + 1, lat, lon, 0.1 * k, -0.07 * k, 1.5 * k) == ref


# -- publishers -------------------------------------------------------------------------------


async def _start_time(t0: Any) -> float:
    """Wait until the orchestrator has set the shared start instant (UTC s)."""
    while t0.value <= 0.0:  # noqa: ASYNC110  (a value shared between processes, not an Event)
        await asyncio.sleep(0.02)
    return float(t0.value)


def _publisher(sw: Swarm, rows: list[int], ports: list[int], password: str, ca: str,
               start: Any, periods: int, ready: Any, out: Any) -> None:
    """Child process: publish the states of ``rows`` on schedule (paho, no event loop: the
    cheapest real client, so that the publishers leave the cores to broker and companions)."""
    frame = EnuFrame(ORIGIN)
    rws = np.array(rows, dtype=np.int64)
    centres, _, _, sid = sw.layout()
    region = region_of(centres, len(ports))
    grid = CellGrid(CELL_M)
    glat, glon, _ = frame.to_geodetic(np.column_stack([centres[rws], np.full(len(rws), ALT_UP_M)]))
    tpls = [template(int(sid[r]), GeoPoint(float(glat[k]), float(glon[k]), ORIGIN.alt_m + ALT_UP_M))
            for k, r in enumerate(rws)]
    slot = sw.slot_of()[rws]
    by_slot = [np.flatnonzero(slot == s) for s in range(sw.slots)]
    ctx = ssl.create_default_context(cafile=ca)
    clients = []
    for b, port in enumerate(ports):
        c = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"bench-pub-{os.getpid()}-{b}",
                        protocol=mqtt.MQTTv311)
        c.username_pw_set("bench", password)
        c.tls_set_context(ctx)
        c.max_queued_messages_set(0)
        c.connect(HOST, port, keepalive=60)
        sock = c.socket()
        if isinstance(sock, socket.socket):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        deadline = time.monotonic() + 30.0
        while not c.is_connected():
            c.loop(0.1)
            if time.monotonic() > deadline:
                raise RuntimeError("publisher could not connect")
        clients.append(c)
    ready.set()
    while start.value <= 0.0:
        time.sleep(0.02)
    t0 = float(start.value)
    sent = 0
    lag: list[float] = []
    cpu0 = time.process_time()
    for m in range(periods):
        for s in range(sw.slots):
            ks = by_slot[s]
            if ks.size == 0:
                continue
            t_rel = (m + s / sw.slots) / sw.rate_hz
            while (wait := t0 + t_rel - time.time()) > 0.0:
                for c in clients:
                    c.loop(min(wait, 0.5))  # keepalive, acks; returns early on traffic
            lag.append(time.time() - (t0 + t_rel))
            en = sw.positions(t_rel, rws[ks])
            vel = sw.velocities(t_rel, rws[ks])
            lat, lon, _ = frame.to_geodetic(np.column_stack([en, np.full(ks.size, ALT_UP_M)]))
            travelled = STEP_M * m
            for j, k in enumerate(ks):
                r = int(rws[k])
                payload = stamp(tpls[k], int(time.time() * 1000), m + 1, float(lat[j]),
                                float(lon[j]), float(vel[j, 1]), float(vel[j, 0]), travelled)
                cell = grid.cell(float(en[j, 0]), float(en[j, 1]))
                info = clients[int(region[r])].publish(TOPICS.cell_state(cell, int(sid[r])), payload, 0)
                if info.rc != mqtt.MQTT_ERR_SUCCESS:
                    raise RuntimeError(f"publish failed: {mqtt.error_string(info.rc)}")
                sent += 1
    cpu = time.process_time() - cpu0
    for c in clients:
        c.loop(0.2)
        c.disconnect()
    out.put({"sent": sent, "cpu_s": cpu, "lag_p99_s": _pct(lag, 99.0) if lag else 0.0})


# -- subscriber companions --------------------------------------------------------------------


def _config_text(sw: Swarm, sysid: int, port: int, ca: str, cred: str, goal: tuple[float, float]) -> str:
    slow = REAL_RATE_HZ / sw.rate_hz  # time runs this much slower than in a 10 Hz swarm
    return f"""
[origin]
lat_deg = {ORIGIN.lat_deg}
lon_deg = {ORIGIN.lon_deg}
alt_m = {ORIGIN.alt_m}
[planner]
max_speed_mps = {10.0 / slow}
min_speed_mps = {5.0 / slow}
[[vehicle]]
system_id = {sysid}
link = "udpin:127.0.0.1:14550"
goal = {{ east_m = {goal[0]}, north_m = {goal[1]}, up_m = {ALT_UP_M} }}
[swarm]
enabled = true
broker_host = "{HOST}"
broker_port = {port}
ca_file = "{ca}"
credentials_file = "{cred}"
swarm_name = "{TOPICS.swarm}"
topic_prefix = "{TOPICS.prefix}"
state_stale_s = {2.0 * slow}
brake_after_s = {3.0 * slow}
cells = true
cell_size_m = {CELL_M}
"""


def _companions(sw: Swarm, picks: list[int], ports: list[int], creds: list[str], ca: str,
                t0: Any, stop: Any, periods: int, ready: Any, out: Any) -> None:
    out.put(asyncio.run(_fly_companions(sw, picks, ports, creds, ca, t0, stop, periods, ready)))


async def _fly_companions(sw: Swarm, picks: list[int], ports: list[int], creds: list[str],
                          ca: str, start: Any, stop: Any, periods: int,
                          ready: Any) -> dict[str, Any]:
    t0 = 0.0
    centres, _, _, sid = sw.layout()
    region = region_of(centres, len(ports))
    nodes: list[SwarmNode] = []
    rx: list[list[tuple[int, int, float, float]]] = [[] for _ in picks]  # sysid, seq, t_rel, lat ms
    for k, r in enumerate(picks):
        text = _config_text(sw, int(sid[r]), ports[int(region[r])], ca, creds[k],
                            (float(centres[r, 0]), float(centres[r, 1])))
        cfg = parse_config(text, f"bench-{k}.toml")
        node = SwarmNode(cfg, swarm_settings(cfg.swarm, cfg.path))
        inner = node.client.receiver

        def receive(topic: str, payload: bytes, now: float, inner: Any = inner, node: SwarmNode = node,
                    log: list[tuple[int, int, float, float]] = rx[k]) -> None:
            before = node.validator.accepted
            inner(topic, payload, now)
            if node.validator.accepted > before and "/cell/" in topic:
                st = node.table.state(TOPICS.parse(topic)[0])
                if st is not None:
                    log.append((st.sysid, st.seq, now - t0, now * 1000.0 - st.utc_ms))

        node.client.receiver = receive
        nodes.append(node)
    stale_s = nodes[0].table.swarm.state_stale_s
    view = view_m(nodes[0].table.planner, nodes[0].table.swarm)
    missed: set[tuple[int, int]] = set()
    checks = 0
    in_cells: list[list[int]] = [[] for _ in picks]  # aircraft in the cells heard, per check
    grid = CellGrid(CELL_M)
    own_rows = np.array(picks, dtype=np.int64)
    async with asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(n.run(), name=f"companion {k}") for k, n in enumerate(nodes)]
        for n in nodes:
            await n.client.wait_subscribed()
        # Subscribe the cells of the start positions before the clock starts.
        first = sw.positions(0.0, own_rows)
        for k, n in enumerate(nodes):
            n.client.follow([(float(first[k, 0]), float(first[k, 1]))])
        await asyncio.sleep(1.0)
        ready.set()
        t0 = await _start_time(start)
        dt = 1.0 / (sw.rate_hz * CHECKS_PER_PERIOD)
        t_warm = WARMUP_PERIODS / sw.rate_hz
        tick = 0
        while True:
            t_rel = time.time() - t0
            if 0.0 < stop.value < time.time():  # the publishers are done, and SETTLE_S more
                break
            everyone = sw.positions(t_rel)
            mine = everyone[own_rows]
            vel = sw.velocities(t_rel, own_rows)
            for k, (node, r) in enumerate(zip(nodes, picks, strict=True)):
                own = FleetInput(
                    np.array([sid[r]], dtype=np.int64),
                    np.array([[mine[k, 0], mine[k, 1], ALT_UP_M]]),
                    np.array([[vel[k, 0], vel[k, 1], 0.0]]),
                    np.array([[centres[r, 0], centres[r, 1], ALT_UP_M]]),
                    np.array([STEP_M * t_rel * sw.rate_hz]), np.array([True]), np.zeros(1))
                node.plan_input(own, time.time())
                if t_rel < t_warm or t_rel > periods / sw.rate_hz:
                    continue
                checks += 1
                assert node.cells is not None
                cx = np.floor(everyone[:, 0] / grid.size_m).astype(np.int64)
                cy = np.floor(everyone[:, 1] / grid.size_m).astype(np.int64)
                heard = node.cells.active
                in_cells[k].append(sum((int(a), int(b)) in heard for a, b in zip(cx, cy, strict=True)
                                       if abs(a - cx[r]) <= 3 and abs(b - cy[r]) <= 3) - 1)
                d = np.hypot(everyone[:, 0] - mine[k, 0], everyone[:, 1] - mine[k, 1])
                for j in np.flatnonzero(d <= SENSING_M):
                    if j == r:
                        continue
                    st = node.table.state(int(sid[j]))
                    if st is None or time.time() - st.utc_ms / 1000.0 > stale_s:
                        missed.add((min(r, int(j)), max(r, int(j))))
            tick += 1
            await asyncio.sleep(max(0.0, t0 + tick * dt - time.time()) if t_rel >= 0 else -t_rel)
        for t in tasks:
            t.cancel()
    # Loss: every state sent from inside a companion's view square (shrunk by a margin) in
    # the judged window must have arrived.
    expected = received = 0
    lat_ms: list[float] = []
    inbound: list[float] = []
    window = (periods - WARMUP_PERIODS) / sw.rate_hz
    for k, r in enumerate(picks):
        got = {(s, q) for s, q, t, _ in rx[k] if t >= 0}
        inbound.append(sum(1 for _, _, t, _ in rx[k] if t_warm <= t < periods / sw.rate_hz) / window)
        lat_ms += [lat for _, _, t, lat in rx[k] if t >= t_warm]
        me_c = centres[r]
        near = np.flatnonzero(np.max(np.abs(centres - me_c), axis=1) <= view + 2 * ORBIT_M + SPACING_M)
        near = near[near != r]
        for m in range(WARMUP_PERIODS, periods):
            tp = sw.publish_time(near, m)
            pj = np.stack([sw.positions(float(t), np.array([j]))[0] for t, j in zip(tp, near, strict=True)]) \
                if near.size else np.zeros((0, 2))
            pk = np.stack([sw.positions(float(t), np.array([r]))[0] for t in tp]) if near.size else pj
            inside = np.max(np.abs(pj - pk), axis=1) <= view - LOSS_MARGIN_M
            for j in near[inside]:
                expected += 1
                received += (int(sid[j]), m + 1) in got
    return {"inbound": inbound, "lat_ms": lat_ms,
            "cells_aircraft": [float(np.mean(x)) if x else 0.0 for x in in_cells],
            "expected": expected, "received": received,
            "missed": len(missed), "checks": checks,
            "rejected": [dict(n.validator.rejected) for n in nodes],
            "forgotten": [n.forgotten for n in nodes],
            "cells": [n.cells.changes if n.cells is not None else 0 for n in nodes]}


def _pct(xs: Sequence[float], q: float) -> float:
    if len(xs) < 2:
        return float(xs[0]) if xs else float("nan")
    return statistics.quantiles(xs, n=1000, method="inclusive")[int(q * 10) - 1]


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(n: int, brokers: int, rate_hz: float, periods: int) -> dict[str, Any]:
    """One run: start the broker(s), the companions, the publishers; return the row."""
    sw = Swarm(n, rate_hz)
    picks = samples(sw)
    _, _, _, sid = sw.layout()
    users: dict[str, tuple[str, Sequence[int]]] = {
        f"vehicle{int(sid[r])}": (secrets.token_urlsafe(12), [int(sid[r])]) for r in picks}
    users["bench"] = (secrets.token_urlsafe(12), list(range(1, ID_TILE * ID_TILE + 1)))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        pki = make_pki(d / "pki")
        if brokers == 1:
            bs = [Mosquitto(d / "broker", pki, users)]
        else:
            edge = edge_for(parse_config(_config_text(sw, 1, 1, "", "", (0.0, 0.0))).planner,
                            parse_config(_config_text(sw, 1, 1, "", "", (0.0, 0.0))).swarm,
                            "east", 0.0)
            bs = list(bridged_pair(d / "brokers", pki, edge, users=users))
        for b in bs[::-1]:
            b.start()
        try:
            if brokers == 2:
                wait_bridged(bs[1])
            ports = [b.port for b in bs]
            creds = [str(bs[0].credentials_file(f"vehicle{int(sid[r])}")) for r in picks]
            spawn = mp.get_context("spawn")
            out = spawn.Queue()
            cout = spawn.Queue()
            ready = [spawn.Event() for _ in range(PUBLISHERS + 1)]
            t0 = spawn.Value("d", 0.0)
            stop = spawn.Value("d", 0.0)
            comp = spawn.Process(target=_companions, args=(
                sw, picks, ports, creds, str(pki.ca_crt), t0, stop, periods, ready[0], cout))
            rows = np.arange(n)
            pubs = [spawn.Process(target=_publisher, args=(
                sw, [int(r) for r in rows[p::PUBLISHERS]], ports, users["bench"][0],
                str(pki.ca_crt), t0, periods, ready[p + 1], out)) for p in range(PUBLISHERS)]
            for p in [comp, *pubs]:
                p.start()
            for e in ready:
                if not e.wait(60):
                    raise RuntimeError("a publisher or the companions did not connect")
            cpu0 = [_cpu_s(b.proc.pid) for b in bs if b.proc is not None]
            t0.value = time.time() + START_DELAY_S
            wall = periods / rate_hz + SETTLE_S + START_DELAY_S + 60.0
            pub = [out.get(timeout=wall + 60) for _ in pubs]
            stop.value = time.time() + SETTLE_S  # states sent late still count when they arrive
            res = cout.get(timeout=120)
            cpu1 = [_cpu_s(b.proc.pid) for b in bs if b.proc is not None]
            for p in [*pubs, comp]:
                p.join(10)
        finally:
            for b in bs:
                b.stop()
    inbound = float(np.mean(res["inbound"]))
    # What the cells heard hold: their aircraft x the rate (inbound should match it).
    cells_msg_s = float(np.mean(res["cells_aircraft"])) * rate_hz
    loss = 1.0 - res["received"] / res["expected"] if res["expected"] else 0.0
    seconds = periods / rate_hz
    return {
        "n": n, "brokers": brokers, "rate_hz": rate_hz,
        "inbound_per_companion_msg_s": round(inbound, 2),
        "inbound_min_max_msg_s": [round(min(res["inbound"]), 2), round(max(res["inbound"]), 2)],
        "cells_aircraft_x_rate_msg_s": round(cells_msg_s, 2),
        "broker_out_msg_s": round(n * inbound, 1),
        "unsharded_broker_out_msg_s": round(float(n) * n * rate_hz, 1),
        "published_msg_s": round(sum(p["sent"] for p in pub) / seconds, 1),
        "latency_p50_ms": round(_pct(res["lat_ms"], 50.0), 2),
        "latency_p99_ms": round(_pct(res["lat_ms"], 99.0), 2),
        "loss": round(loss, 5), "expected": res["expected"],
        "missed_neighbours": res["missed"], "checks": res["checks"],
        "publisher_cpu_pct": round(100.0 * sum(p["cpu_s"] for p in pub) / seconds, 1),
        "publisher_lag_p99_ms": round(1000.0 * max(p["lag_p99_s"] for p in pub), 1),
        "broker_cpu_pct": [round(100.0 * (b - a) / seconds, 1) for a, b in zip(cpu0, cpu1, strict=True)],
        "rejected": res["rejected"], "cell_changes": res["cells"], "forgotten": res["forgotten"],
        "load_average_1min": round(os.getloadavg()[0], 1),
    }


def main() -> None:
    """Print the table (and with --json one object last)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="100,1000,10000")
    p.add_argument("--brokers", default="1,2")
    p.add_argument("--rate-hz", type=float, default=0.1)
    p.add_argument("--periods", type=int, default=12, help="states per aircraft in each run")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    _check_stamp()
    sizes = [int(x) for x in a.sizes.split(",") if x]
    nbrokers = [int(x) for x in a.brokers.split(",") if x]
    if any(b not in (1, 2) for b in nbrokers) or any(s < 16 for s in sizes):
        p.error("--brokers takes 1 and/or 2; sizes are at least 16")
    if a.periods <= WARMUP_PERIODS + 2:
        p.error(f"--periods must exceed {WARMUP_PERIODS + 2}")
    print(f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
          f"{a.rate_hz:g} Hz states for every N (time slowed {REAL_RATE_HZ / a.rate_hz:g}x), "
          f"{a.periods} states per aircraft, one aircraft per {SPACING_M:g} m square, "
          f"{CELL_M:g} m cells, {SAMPLES} sampled companions, TLS + password + ACL", flush=True)
    print(f"{'N':>6} {'brokers':>7} {'in/companion':>12} {'(min-max)':>13} {'broker out':>11} "
          f"{'unsharded':>12} {'p50 ms':>7} {'p99 ms':>7} {'loss':>7} {'missed':>6}", flush=True)
    rows = []
    for n in sizes:
        for b in nbrokers:
            r = run(n, b, a.rate_hz, a.periods)
            rows.append(r)
            lo, hi = r["inbound_min_max_msg_s"]
            print(f"{n:>6} {b:>7} {r['inbound_per_companion_msg_s']:>10.2f}/s {lo:>6.2f}-{hi:<6.2f} "
                  f"{r['broker_out_msg_s']:>9.0f}/s {r['unsharded_broker_out_msg_s']:>10.0f}/s "
                  f"{r['latency_p50_ms']:>7.1f} {r['latency_p99_ms']:>7.1f} {100 * r['loss']:>6.2f}% "
                  f"{r['missed_neighbours']:>6}", flush=True)
            print(f"       published {r['published_msg_s']:.0f} msg/s, publishers "
                  f"{r['publisher_cpu_pct']:.0f} % of a core (lag p99 {r['publisher_lag_p99_ms']:.0f} ms), "
                  f"cells' aircraft x rate {r['cells_aircraft_x_rate_msg_s']:.2f}/s, "
                  f"broker(s) {r['broker_cpu_pct']} %; load average {r['load_average_1min']}; "
                  f"{r['expected']} states expected, "
                  f"{r['checks']} checks; rejected {r['rejected']}", file=sys.stderr, flush=True)
    if a.json:
        keys = ("n", "brokers", "rate_hz", "inbound_per_companion_msg_s", "broker_out_msg_s",
                "latency_p99_ms", "loss", "missed_neighbours")
        print(json.dumps({"rows": [{k: r[k] for k in keys} for r in rows]}))


if __name__ == "__main__":
    main()
