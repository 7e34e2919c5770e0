"""Daemon in-process against fake ArduCopters over loopback UDP: setpoints, gating, stop."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from companion.config import GeoPoint, parse_config
from companion.daemon import Daemon
from companion.flightlog import read_flight_log
from companion.sdnotify import Notifier
from tests.fakecopter import GUIDED, LOITER, FakeCopter, serve

pytestmark = pytest.mark.integration

ORIGIN = GeoPoint(-35.363261, 149.165230, 584.0)


def config(ports: list[int], goals: list[tuple[float, float]], tmp: Path, extra: str = "") -> str:
    text = f"""
[origin]
lat_deg = {ORIGIN.lat_deg}
lon_deg = {ORIGIN.lon_deg}
alt_m = {ORIGIN.alt_m}

[planner]
attraction_gain_per_s = 0.5
goal_radius_m = 20.0

[daemon]
auto_takeoff = true
takeoff_alt_m = 10.0
flight_log = "{tmp / 'flight.jsonl'}"
state_dir = "{tmp / 'state'}"
{extra}
"""
    for k, (port, (e, n)) in enumerate(zip(ports, goals, strict=True)):
        text += f"""
[[vehicle]]
system_id = {k + 1}
link = "udpout:127.0.0.1:{port}"
goal = {{ east_m = {e}, north_m = {n}, up_m = 10.0 }}
"""
    return text


async def wait_for(cond: Callable[[], bool], timeout: float) -> None:
    """Poll ``cond`` every 50 ms; TimeoutError after ``timeout`` s."""
    for _ in range(int(timeout / 0.05)):
        if cond():
            return
        await asyncio.sleep(0.05)
    raise TimeoutError(f"condition not met in {timeout} s")


async def test_fly_two_copters_then_sigterm_brakes(tmp_path: Path) -> None:
    c1 = FakeCopter(1, ORIGIN, (0.0, 0.0, 0.0))
    c2 = FakeCopter(2, ORIGIN, (200.0, 0.0, 0.0))
    (p1, port1), (p2, port2) = await serve(c1), await serve(c2)
    text = config([port1, port2], [(0.0, 40.0), (200.0, -40.0)], tmp_path)
    (tmp_path / "c.toml").write_text(text)
    cfg = parse_config(text, str(tmp_path / "c.toml"))
    d = Daemon(cfg, notifier=Notifier({}))
    tasks = [asyncio.create_task(p1.run()), asyncio.create_task(p2.run())]
    run = asyncio.create_task(d.run())
    try:
        await wait_for(lambda: all(v.arrived for v in d.fleet.vehicles.values()), 30.0)
        for c, goal in ((c1, (0.0, 40.0)), (c2, (200.0, -40.0))):
            assert math.dist(c.pos[:2], goal) < 3.0
            assert abs(c.pos[2] - 10.0) < 1.5
        d._stop.set()
        async with asyncio.timeout(2.0):
            assert await run == 0
    finally:
        for t in tasks:
            t.cancel()
    # On the wire, as ArduPilot and PX4 read it.
    sp = c1.setpoints
    assert len(sp) > 20
    for m in sp:
        assert m.coordinate_frame == 1 and m.type_mask == 3527
        assert (m.target_system, m.target_component) == (1, 1)
        assert m.get_srcComponent() == 191
    moving = [m for m in sp if math.hypot(m.vx, m.vy) > 3.0]
    assert moving and all(m.vx > 0 for m in moving)  # goal due north: +x in NED
    assert [m.vz for m in sp[-3:]] == [0.0, 0.0, 0.0] and sp[-1].vx == 0.0  # braked
    boot = [m.time_boot_ms for m in sp]
    assert boot == sorted(boot) and boot[-1] > 1000
    hb = c1.heartbeats[-1]
    assert (hb.type, hb.autopilot) == (18, 8)
    intervals = [m for m in c1.commands if m.command == 511]
    assert intervals and (intervals[0].param1, intervals[0].param2) == (33, 100000)
    recs = list(read_flight_log(tmp_path / "flight.jsonl"))
    assert recs[0]["type"] == "meta" and recs[0]["source"] == "run"
    assert any(r["type"] == "step" for r in recs)
    assert {r["sysid"] for r in recs if r.get("event") == "arrived"} == {1, 2}
    assert (tmp_path / "state" / "travelled.json").exists()


async def test_loiter_gets_no_setpoints_until_guided(tmp_path: Path) -> None:
    c1 = FakeCopter(1, ORIGIN, (0.0, 0.0, 10.0), mode=LOITER, armed=True)
    p1, port1 = await serve(c1)
    text = config([port1], [(0.0, 40.0)], tmp_path).replace("auto_takeoff = true",
                                                            "auto_takeoff = false")
    d = Daemon(parse_config(text), notifier=Notifier({}))
    tasks = [asyncio.create_task(p1.run())]
    run = asyncio.create_task(d.run())
    try:
        await asyncio.sleep(2.0)
        assert c1.setpoints == []
        assert not [m for m in c1.commands if m.command in (176, 400, 22)]  # pilot authority
        assert np.linalg.norm(c1.pos[:2]) < 0.1
        c1.mode = GUIDED
        await wait_for(lambda: c1.pos[1] > 5.0, 10.0)
        assert c1.setpoints
    finally:
        d._stop.set()
        await asyncio.wait_for(run, 2.0)
        for t in tasks:
            t.cancel()
