"""Benchmark of the whole stack: sitl-stub with N vehicles <-> the daemon over loopback UDP.

The stub runs as its own process; the daemon runs in this process (so its tick times and
latencies can be read directly). Every vehicle takes off (auto_takeoff) and flies north in
a grid 40 m apart; once most are flying, ``--seconds`` of ticks are measured:
tick compute time (p50/p99/max), telemetry-to-setpoint latency (position received ->
setpoint sent, p50/p99), the daemon's CPU per vehicle, the CPU time of the tick itself
(without the time the process waited for a core), the stub's CPU, and at the end the time
of one full garbage collection with the daemon's long-lived objects frozen and without, and
the mean number of neighbours within the planner's reach (r_u + s) of a vehicle.

    .venv/bin/python benchmarks/bench_stack.py --vehicles 10 100 1000 --seconds 10

``--attach`` also serves the live map and /metrics (``[status] http_listen``, ``metrics``) and
attaches, from a separate process as a browser and Prometheus would be, one WebSocket viewer
of the map and one scraper of /metrics every SCRAPE_PERIOD_S while the ticks are measured.

MAVLink system ids are 8-bit, so one link carries at most MAX_PER_LINK vehicles; larger
fleets are spread evenly over several links (UDP ports), each with system ids from 1, as
vehicles are told apart by (link, system id).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from companion.assemble import build_daemon
from companion.config import Config, load_config
from companion.daemon import Daemon
from companion.demo import free_udp_ports
from companion.sdnotify import Notifier

SPACING_M = 40.0
FLYING_FRACTION = 0.95  # measure once this share of the fleet is being commanded
SETUP_TIMEOUT_S = 90.0


MAX_PER_LINK = 249  # MAVLink system ids are 8-bit; 250 is the daemon's own, 255 a GCS's
SCRAPE_PERIOD_S = 1.0  # --attach: /metrics scraped this often (Prometheus' default is 15 s)
CLIENT_START_S = 5.0  # --attach: time given to the viewer and scraper to connect
CLIENT_STOP_S = 5.0


def make_config(n: int, ports: list[int], tmp: Path, http_port: int | None = None) -> Path:
    """N vehicles spread evenly over the daemon links (udpin), 40 m grid, goals 5 km north."""
    per_link = math.ceil(n / len(ports))
    if per_link > MAX_PER_LINK:
        raise SystemExit(f"at most {MAX_PER_LINK} vehicles per link: give more ports")
    cols = math.ceil(math.sqrt(n))
    lines = [
        "[origin]", "lat_deg = -35.363261", "lon_deg = 149.165230", "alt_m = 584.0", "",
        "[stub]", "position_estimate_s = 0.5", "takeoff_ready_s = 1.0", "",
        "[daemon]", "auto_takeoff = true", "takeoff_alt_m = 5.0",
        f'control_socket = "{tmp / "control.sock"}"', "",
    ]
    if http_port is not None:
        lines += ["[status]", f'http_listen = "127.0.0.1:{http_port}"', "metrics = true", ""]
    for k in range(n):
        e, nn = (k % cols) * SPACING_M, (k // cols) * SPACING_M
        link, sysid = divmod(k, per_link)
        lines += [
            "[[vehicle]]", f"system_id = {sysid + 1}",
            f'link = "udpin:127.0.0.1:{ports[link]}"',
            f"start = {{ east_m = {e}, north_m = {nn}, up_m = 0.0 }}",
            f"goal = {{ east_m = {e}, north_m = {nn + 5000.0}, up_m = 5.0 }}", "",
        ]
    p = tmp / f"bench-{n}.toml"
    p.write_text("\n".join(lines))
    return p


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, from /proc (Linux)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def clients(url: str) -> None:
    """--client-for: one WebSocket viewer of the map and one /metrics scraper, until SIGTERM.

    Prints one JSON line at the end: frames received, vehicles in the last, scrapes done.
    """
    import json

    import aiohttp

    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    got = {"frames": 0, "vehicles": 0, "scrapes": 0, "scrape_errors": 0}
    async with aiohttp.ClientSession() as s:

        async def view() -> None:
            async with s.ws_connect(url + "/ws", max_msg_size=0) as ws:
                async for msg in ws:
                    got["frames"] += 1
                    got["vehicles"] = len(json.loads(msg.data)["vehicles"]["id"])

        async def scrape() -> None:
            while True:
                async with s.get(url + "/metrics") as r:
                    await r.read()
                    got["scrapes" if r.status == 200 else "scrape_errors"] += 1
                await asyncio.sleep(SCRAPE_PERIOD_S)

        tasks = [asyncio.create_task(view()), asyncio.create_task(scrape())]
        await stop.wait()
        for t in tasks:
            t.cancel()
    print(json.dumps(got), flush=True)


def start_clients(url: str) -> subprocess.Popen[str]:
    """The viewer and the scraper in their own process (as a browser and Prometheus are)."""
    return subprocess.Popen([sys.executable, __file__, "--client-for", url],
                            stdout=subprocess.PIPE, text=True)


def stop_clients(proc: subprocess.Popen[str]) -> dict[str, float]:
    """Stop the clients; what they saw."""
    import json

    proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=CLIENT_STOP_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    lines = out.strip().splitlines()
    got: dict[str, float] = json.loads(lines[-1]) if lines else {}
    return got


async def start_flying(cfg: Config) -> tuple[Daemon, asyncio.Task[int]]:
    """Start the daemon in this process; return once FLYING_FRACTION of the fleet is commanded."""
    n = len(cfg.vehicles)
    d = build_daemon(cfg, notifier=Notifier({}))
    run = asyncio.create_task(d.run())
    t0 = time.monotonic()
    while sum(v.controllable() for v in d.fleet.vehicles.values()) < FLYING_FRACTION * n:
        if time.monotonic() - t0 > SETUP_TIMEOUT_S:
            flying = sum(v.controllable() for v in d.fleet.vehicles.values())
            d.stop()
            await run
            raise SystemExit(f"only {flying}/{n} vehicles flying after {SETUP_TIMEOUT_S} s")
        await asyncio.sleep(0.2)
    return d, run


async def measure(cfg_path: Path, seconds: float, stub_pid: int) -> dict[str, float]:
    """Run the daemon against an already running stub; return the figures."""
    cfg = load_config(cfg_path)
    n = len(cfg.vehicles)
    d, run = await start_flying(cfg)
    viewer = None
    if cfg.status.http_listen:
        viewer = start_clients(f"http://{cfg.status.http_listen}")
        await asyncio.sleep(CLIENT_START_S)
    d.tick_s.clear()
    d.tick_cpu_s.clear()
    d.latency_s.clear()
    ticks0, sent0, over0 = d.ticks, d.setpoints_sent, d.overruns
    cpu0, wall0, stub0 = time.process_time(), time.monotonic(), cpu_seconds(stub_pid)
    await asyncio.sleep(seconds)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    stub_cpu = cpu_seconds(stub_pid) - stub0
    ticks, sent, over = d.ticks - ticks0, d.setpoints_sent - sent0, d.overruns - over0
    tick = np.array(d.tick_s) * 1e3
    tick_cpu = np.array(d.tick_cpu_s) * 1e3
    lat = np.array(d.latency_s) * 1e3
    seen = await asyncio.to_thread(stop_clients, viewer) if viewer is not None else {}
    frame_ms, scrape_ms = status_costs(d)
    gc_frozen_ms, gc_all_ms = full_collections()
    neighbours = neighbours_in_range(d, cfg)
    d.stop()
    await run
    return {
        "vehicles": n, "ticks": ticks, "tick_hz": ticks / wall, "overruns": over,
        "tick_p50_ms": float(np.percentile(tick, 50)), "tick_p99_ms": float(np.percentile(tick, 99)),
        "tick_max_ms": float(tick.max()),
        "tick_cpu_p50_ms": float(np.percentile(tick_cpu, 50)),
        "tick_cpu_p99_ms": float(np.percentile(tick_cpu, 99)),
        "lat_p50_ms": float(np.percentile(lat, 50)), "lat_p99_ms": float(np.percentile(lat, 99)),
        "setpoints_per_s": sent / wall, "cpu_pct": 100.0 * cpu / wall,
        "cpu_us_per_vehicle_s": 1e6 * cpu / wall / n, "stub_cpu_pct": 100.0 * stub_cpu / wall,
        "gc_frozen_ms": gc_frozen_ms, "gc_all_ms": gc_all_ms, "neighbours": neighbours,
        "map_frames": float(seen.get("frames", 0)), "map_vehicles": float(seen.get("vehicles", 0)),
        "scrapes": float(seen.get("scrapes", 0)), "frame_ms": frame_ms, "scrape_ms": scrape_ms,
    }


def neighbours_in_range(d: Daemon, cfg: Config) -> float:
    """Mean number of other vehicles within r_u + s (the planner's reach) of a vehicle, now."""
    pos = d.fleet.snapshot(d.now()).pos[:, :2]
    if pos.shape[0] < 2:
        return 0.0
    reach = cfg.planner.danger_radius_m + cfg.planner.warning_band_m
    return 2.0 * len(cKDTree(pos).query_pairs(reach)) / float(pos.shape[0])


def status_costs(d: Daemon, repeat: int = 5) -> tuple[float, float]:
    """Milliseconds of the daemon's loop one live-map frame (view, snapshot, JSON) and one
    /metrics scrape (collect and format) take at this fleet size, best of ``repeat``."""
    import json

    from prometheus_client import generate_latest

    from companion.status.metrics import DaemonCollector, registry_for
    from companion.status.view import SafetyWindow, fleet_view, map_snapshot

    frame, scrape = math.inf, math.inf
    reg = registry_for(DaemonCollector(d, SafetyWindow(60.0), 60.0, d.now))
    for _ in range(repeat):
        t = time.perf_counter()
        json.dumps(map_snapshot(fleet_view(d, d.now())), separators=(",", ":"))
        frame = min(frame, (time.perf_counter() - t) * 1e3)
        t = time.perf_counter()
        generate_latest(reg)
        scrape = min(scrape, (time.perf_counter() - t) * 1e3)
    return frame, scrape


def full_collections() -> tuple[float, float]:
    """Time of one full cyclic-GC collection (ms) as the daemon runs, and with nothing frozen.

    The daemon freezes its long-lived objects (Daemon._freeze_heap); the second figure is what
    a full collection would cost inside a tick without that.
    """
    t = time.perf_counter()
    gc.collect()
    frozen = (time.perf_counter() - t) * 1e3
    gc.unfreeze()
    t = time.perf_counter()
    gc.collect()
    unfrozen = (time.perf_counter() - t) * 1e3
    gc.freeze()
    return frozen, unfrozen


def free_tcp_port() -> int:
    """A loopback TCP port the OS says is free right now."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bench(n: int, seconds: float, attach: bool = False) -> dict[str, float]:
    """Start a stub for N vehicles, measure (with a map viewer and a scraper if asked), stop it."""
    with tempfile.TemporaryDirectory() as tmp:
        ports = free_udp_ports(math.ceil(n / MAX_PER_LINK))
        cfg = make_config(n, ports, Path(tmp), free_tcp_port() if attach else None)
        stub = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--config", str(cfg)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            return asyncio.run(measure(cfg, seconds, stub.pid))
        finally:
            stub.send_signal(signal.SIGTERM)
            try:
                stub.wait(5)
            except subprocess.TimeoutExpired:
                stub.kill()


def main() -> int:
    """Print one line of figures per fleet size."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--attach", action="store_true",
                    help="serve the live map and /metrics; attach one viewer and one scraper")
    ap.add_argument("--client-for", metavar="URL", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client_for:
        asyncio.run(clients(args.client_for))
        return 0
    os.environ.pop("NOTIFY_SOCKET", None)
    print(f"{'N':>5} {'tick Hz':>7} {'tick p50':>8} {'p99':>7} {'max':>7} {'lat p50':>8} "
          f"{'p99':>7} {'sp/s':>7} {'CPU %':>6} {'CPU us/veh/s':>12} overruns stub CPU %  tick CPU p50 / p99"
          "  full GC frozen / all  neighbours  frame / scrape cost"
          + ("  map frames / vehicles  scrapes" if args.attach else ""))
    for n in args.vehicles:
        r = bench(n, args.seconds, args.attach)
        print(f"{r['vehicles']:>5.0f} {r['tick_hz']:>7.2f} {r['tick_p50_ms']:>6.2f}ms "
              f"{r['tick_p99_ms']:>5.2f}ms {r['tick_max_ms']:>5.1f}ms {r['lat_p50_ms']:>6.1f}ms "
              f"{r['lat_p99_ms']:>5.1f}ms {r['setpoints_per_s']:>7.0f} {r['cpu_pct']:>6.1f} "
              f"{r['cpu_us_per_vehicle_s']:>12.0f} {r['overruns']:>8.0f} {r['stub_cpu_pct']:>10.1f}  "
              f"{r['tick_cpu_p50_ms']:.2f}ms / {r['tick_cpu_p99_ms']:.2f}ms  "
              f"{r['gc_frozen_ms']:.1f}ms / {r['gc_all_ms']:.1f}ms  {r['neighbours']:.1f}  "
              f"{r['frame_ms']:.2f}ms / {r['scrape_ms']:.2f}ms"
              + (f"  {r['map_frames']:.0f} / {r['map_vehicles']:.0f}  {r['scrapes']:.0f}"
                 if args.attach else ""),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
