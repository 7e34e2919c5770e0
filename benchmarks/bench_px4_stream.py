"""PX4 at its onboard link's full stream load: is any position dropped? The whole stack.

`sitl-stub --autopilot px4` streams what PX4's onboard MAVLink instance streams by default
(~390 frames/s, ~24 kB/s a vehicle; docs/stub.md), the daemon runs in this process, every
vehicle takes off and flies (bench_stack's grid). Over ``--seconds`` it counts, per vehicle
and second, the frames and bytes that reached the daemon, the positions it took, and every
frame it did not take (over the input budget, bad CRC, refused by reason); and how many
vehicles were ever not healthy. Two settings: the daemon's default (it asks PX4 for
GLOBAL_POSITION_INT at the tick rate and switches the unused streams off), and
``--keep-streams`` (`[daemon] quiet_streams = false`: the full load all along).

    .venv/bin/python -m benchmarks.bench_px4_stream --vehicles 1 10 100 --seconds 10 [--keep-streams]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import tempfile
import time
from pathlib import Path

from benchmarks.bench_stack import MAX_PER_LINK, make_config, start_flying
from benchmarks.faultrun import start_stub
from companion.config import load_config
from companion.daemon import Daemon
from companion.demo import free_udp_ports
from companion.fleet import LinkState
from companion.mavlink import LinkCounters
from tests.harness import stop_processes


def px4_config(n: int, ports: list[int], tmp: Path, keep_streams: bool) -> Path:
    """bench_stack's fleet, the stub as PX4 at its onboard stream load."""
    p = make_config(n, ports, tmp)
    text = p.read_text().replace("[stub]\n", '[stub]\nautopilot = "px4"\npx4_stream = "onboard"\n', 1)
    text = text.replace("[daemon]\n", f"[daemon]\nquiet_streams = {str(not keep_streams).lower()}\n", 1)
    p.write_text(text)
    return p


def totals(d: Daemon) -> tuple[LinkCounters, int]:
    """Counters of every link of the daemon, merged, and the datagrams over its budget."""
    c = LinkCounters()
    dropped = 0
    for link in d.links.values():
        c.merge(link.counters)
        dropped += link.ingress_dropped
    return c, dropped


async def measure(cfg_path: Path, seconds: float) -> dict[str, float]:
    """Fly the fleet, then count what arrived and what was taken over ``seconds``."""
    cfg = load_config(cfg_path)
    n = len(cfg.vehicles)
    d, run = await start_flying(cfg)
    c0, drop0 = totals(d)
    rej0 = sum(d.fleet.rejected.values()) + sum(c0.rejected.values())
    fixes0 = sum(v.fixes for v in d.fleet.vehicles.values())
    unhealthy: set[int] = set()
    wall0 = time.monotonic()
    while (t := time.monotonic() - wall0) < seconds:
        unhealthy |= {v.vid for v in d.fleet.vehicles.values() if v.state is not LinkState.HEALTHY}
        await asyncio.sleep(0.1)
    wall = time.monotonic() - wall0
    c1, drop1 = totals(d)
    rej1 = sum(d.fleet.rejected.values()) + sum(c1.rejected.values())
    fixes = sum(v.fixes for v in d.fleet.vehicles.values()) - fixes0
    d.stop()
    await run
    per = wall * n
    return {
        "vehicles": n, "seconds": round(t, 1),
        "frames_in_per_vehicle_s": round((c1.frames - c0.frames) / per, 1),
        "kB_in_per_vehicle_s": round((c1.bytes_in - c0.bytes_in) / per / 1e3, 2),
        "decoded_per_vehicle_s": round((c1.decoded - c0.decoded) / per, 1),
        "positions_per_vehicle_s": round(fixes / per, 2),
        "ingress_dropped": drop1 - drop0, "bad_crc": c1.bad_crc - c0.bad_crc,
        "rejected": rej1 - rej0, "vehicles_ever_not_healthy": len(unhealthy),
    }


def bench(n: int, seconds: float, keep_streams: bool) -> dict[str, float]:
    """Start a PX4 stub for N vehicles, measure, stop it."""
    with tempfile.TemporaryDirectory() as tmp:
        ports = free_udp_ports(math.ceil(n / MAX_PER_LINK))
        cfg = px4_config(n, ports, Path(tmp), keep_streams)
        stub = start_stub(cfg, Path(tmp) / "truth.jsonl", [], n)
        try:
            return asyncio.run(measure(cfg, seconds))
        finally:
            stop_processes(stub)


def main() -> int:
    """Print one JSON line of figures per fleet size."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[1, 10, 100])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--keep-streams", action="store_true",
                    help="quiet_streams = false: PX4's full default load all along")
    a = ap.parse_args()
    for n in a.vehicles:
        print(json.dumps({"keep_streams": a.keep_streams, **bench(n, a.seconds, a.keep_streams)}),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
