"""Swarm state through one real Mosquitto: messages per second and end-to-end latency.

One process publishes every vehicle's state (the real payload, TLS, password, ACL) at the
planner rate, spread over the tick; subscriber processes (each a companion) receive,
decode and validate everything. Latency is publish call -> subscriber receipt, both on
CLOCK_MONOTONIC (one machine), so no clock offset enters.

Run: ``.venv/bin/python -m benchmarks.bench_mqtt [--vehicles 100] [--rate-hz 10]
[--seconds 10] [--subscribers 1] [--json]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import platform
import socket
import ssl
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import aiomqtt

from companion.config import GeoPoint
from companion.swarm.codec import StateValidator, Topics, VehicleState, encode_state
from tests.mosquitto_fixture import HOST, TOPICS, Mosquitto, make_pki

SLOTS_PER_TICK = 10  # each tick's publishes are spread over this many slots
SETTLE_S = 1.0  # subscribers keep listening this long after the last publish


NODELAY = [(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)]


def _subscriber(port: int, user: str, password: str, ca: str, seconds: float,
                ready: Any, out: Any, nodelay: bool) -> None:
    """Child process: subscribe, record (sysid, seq, t_rx_ns), decode and validate."""

    async def main() -> dict[str, Any]:
        v = StateValidator(Topics(TOPICS.prefix, TOPICS.swarm), max_clock_skew_s=2.0,
                           resync_after_s=2.0)
        rx: dict[tuple[int, int], int] = {}
        decode_ns = 0
        ctx = ssl.create_default_context(cafile=ca)
        async with aiomqtt.Client(HOST, port, username=user, password=password,
                                  tls_context=ctx, identifier=f"bench-sub-{os.getpid()}",
                                  socket_options=NODELAY if nodelay else ()) as c:
            await c.subscribe(TOPICS.all_states())
            ready.set()
            try:
                async with asyncio.timeout(seconds):
                    async for m in c.messages:
                        t = time.monotonic_ns()
                        payload = m.payload if isinstance(m.payload, bytes) else b""
                        r = v.check(m.topic.value, payload, time.time())
                        decode_ns += time.monotonic_ns() - t
                        if isinstance(r, VehicleState):
                            rx[(r.sysid, r.seq)] = t
            except TimeoutError:
                pass
        return {"rx": [[k[0], k[1], t] for k, t in rx.items()], "decode_ns": decode_ns,
                "accepted": v.accepted, "rejected": dict(v.rejected)}

    out.put(asyncio.run(main()))


async def _publish(b: Mosquitto, vehicles: int, rate_hz: float, seconds: float,
                   nodelay: bool) -> dict[tuple[int, int], int]:
    ctx = ssl.create_default_context(cafile=str(b.pki.ca_crt))
    sent: dict[tuple[int, int], int] = {}
    goal = GeoPoint(47.01, 8.01, 520.0)
    loop = asyncio.get_running_loop()
    period = 1.0 / rate_hz
    per_slot = max(1, -(-vehicles // SLOTS_PER_TICK))
    async with aiomqtt.Client(HOST, b.port, username="bench", password=b.password("bench"),
                              tls_context=ctx, identifier="bench-pub",
                              max_queued_outgoing_messages=100_000,
                              socket_options=NODELAY if nodelay else ()) as c:
        t0 = loop.time()
        ticks = int(seconds * rate_hz)
        for k in range(ticks):
            for slot in range(SLOTS_PER_TICK):
                due = t0 + k * period + slot * period / SLOTS_PER_TICK
                await asyncio.sleep(max(0.0, due - loop.time()))
                for sysid in range(1 + slot * per_slot, min(vehicles, (slot + 1) * per_slot) + 1):
                    s = VehicleState(
                        sysid=sysid, utc_ms=int(time.time() * 1000), seq=k,
                        lat_deg=47.0 + sysid * 1e-4, lon_deg=8.0, alt_m=520.0,
                        vel_ned_mps=(5.0, 0.0, 0.0), travelled_m=0.5 * k, goal=goal,
                        status="flying")
                    payload = encode_state(s)
                    sent[(sysid, k)] = time.monotonic_ns()
                    await c.publish(TOPICS.state(sysid), payload, qos=0)
    return sent


def _pct(xs: list[float], q: float) -> float:
    return statistics.quantiles(xs, n=1000, method="inclusive")[int(q * 10) - 1] if len(xs) > 1 else xs[0]


def run(vehicles: int, rate_hz: float, seconds: float, subscribers: int,
        nodelay: bool = True) -> dict[str, Any]:
    """Start a broker, publish, collect; return the figures."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        with Mosquitto(d / "broker", make_pki(d / "pki"), nodelay=nodelay) as b:
            spawn = mp.get_context("spawn")
            out = spawn.Queue()
            ready = [spawn.Event() for _ in range(subscribers)]
            procs = [spawn.Process(target=_subscriber, args=(
                b.port, "ground", b.password("ground"), str(b.pki.ca_crt),
                seconds + 5.0 + SETTLE_S, ready[i], out, nodelay)) for i in range(subscribers)]
            for p in procs:
                p.start()
            for e in ready:
                if not e.wait(30):
                    raise RuntimeError("subscriber did not start")
            cpu0 = os.times()
            t0 = time.monotonic()
            sent = asyncio.run(_publish(b, vehicles, rate_hz, seconds, nodelay))
            wall = time.monotonic() - t0
            cpu1 = os.times()
            results = [out.get(timeout=seconds + 30) for _ in procs]
            for p in procs:
                p.join(10)
    lat_ms: list[float] = []
    received = 0
    decode_ns = 0
    for r in results:
        decode_ns += r["decode_ns"]
        for sysid, seq, t in r["rx"]:
            t_tx = sent.get((sysid, seq))
            if t_tx is not None:
                lat_ms.append((t - t_tx) / 1e6)
                received += 1
    expected = len(sent) * subscribers
    return {
        "tcp_nodelay": nodelay, "vehicles": vehicles, "rate_hz": rate_hz, "seconds": seconds,
        "subscribers": subscribers,
        "published": len(sent), "publish_rate_msgs": len(sent) / wall,
        "received": received, "delivered_rate_msgs": received / wall,
        "loss_pct": 100.0 * (expected - received) / expected if expected else 0.0,
        "latency_ms_p50": _pct(lat_ms, 50.0), "latency_ms_p99": _pct(lat_ms, 99.0),
        "latency_ms_max": max(lat_ms),
        "decode_validate_us": decode_ns / 1e3 / max(received, 1),
        "publisher_cpu_pct": 100.0 * ((cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)) / wall,
        "payload_bytes": len(encode_state(VehicleState(
            1, int(time.time() * 1000), 1, 47.0001, 8.0, 520.0, (5.0, 0.0, 0.0), 0.5,
            GeoPoint(47.01, 8.01, 520.0), "flying"))),
        "rejected": [r["rejected"] for r in results],
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
    }


def main() -> None:
    """Print the figures (or JSON)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=100)
    p.add_argument("--rate-hz", type=float, default=10.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--subscribers", type=int, default=1)
    p.add_argument("--no-nodelay", action="store_true", help="leave Nagle on (broker and clients)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    r = run(a.vehicles, a.rate_hz, a.seconds, a.subscribers, nodelay=not a.no_nodelay)
    if a.json:
        print(json.dumps(r))
        return
    print(f"{r['vehicles']} vehicles x {r['rate_hz']:g} Hz for {r['seconds']:g} s, "
          f"{r['subscribers']} subscriber(s), {r['payload_bytes']} B payload, TLS + password + ACL, "
          f"TCP_NODELAY {'on' if r['tcp_nodelay'] else 'off'}")
    print(f"published  {r['published']} msgs, {r['publish_rate_msgs']:.0f} msg/s "
          f"(publisher {r['publisher_cpu_pct']:.0f} % of a core)")
    print(f"delivered  {r['received']} msgs, {r['delivered_rate_msgs']:.0f} msg/s, "
          f"loss {r['loss_pct']:.2f} %")
    print(f"latency    p50 {r['latency_ms_p50']:.2f} ms  p99 {r['latency_ms_p99']:.2f} ms  "
          f"max {r['latency_ms_max']:.2f} ms")
    print(f"decode+validate {r['decode_validate_us']:.1f} us/msg; rejected {r['rejected']}")
    print(r["machine"])


if __name__ == "__main__":
    main()
