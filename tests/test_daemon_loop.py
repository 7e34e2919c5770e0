"""Daemon in-process against fake ArduCopters over loopback UDP: setpoints, gating, stop."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pytest

from companion.assemble import build_daemon
from companion.config import parse_config
from companion.flightlog import read_flight_log
from companion.sdnotify import Notifier
from tests.configs import ORIGIN, PLANNER, TomlValue, header, udpout, vehicle
from tests.fakecopter import GUIDED, LOITER, FakeCopter, serve

pytestmark = pytest.mark.integration

DETOUR_ARRIVAL_WAIT_S = 45.0  # twice the detour's measured time: room for a loaded machine


def config(ports: list[int], goals: list[tuple[float, float]], tmp: Path,
           planner: Mapping[str, TomlValue] = PLANNER, daemon: Mapping[str, TomlValue] | None = None) -> str:
    """Vehicle k+1 on ``ports[k]`` to ``goals[k]``; ``daemon`` adds to or overrides the [daemon] keys."""
    text = header(planner=planner, daemon={"auto_takeoff": True, "takeoff_alt_m": 10.0,
                                           "flight_log": tmp / "flight.jsonl", "state_dir": tmp / "state",
                                           **(daemon or {})})
    return text + "".join(vehicle(k + 1, udpout(port), goal=(e, n, 10.0))
                          for k, (port, (e, n)) in enumerate(zip(ports, goals, strict=True)))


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
    d = build_daemon(cfg, notifier=Notifier({}))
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
    text = config([port1], [(0.0, 40.0)], tmp_path, daemon={"auto_takeoff": False})
    d = build_daemon(parse_config(text), notifier=Notifier({}))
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


async def test_link_cut_others_avoid_last_known_position_and_pickup(tmp_path: Path) -> None:
    c1 = FakeCopter(1, ORIGIN, (0.0, -60.0, 10.0), mode=GUIDED, armed=True)
    c2 = FakeCopter(2, ORIGIN, (-80.0, 0.0, 10.0), mode=GUIDED, armed=True)
    (p1, port1), (p2, port2) = await serve(c1), await serve(c2)
    text = config([port1, port2], [(0.0, 120.0), (60.0, 0.0)], tmp_path,
                  planner={"warning_band_m": 100.0, **PLANNER},
                  daemon={"stale_radius_growth_mps": 3.0, "auto_takeoff": False})
    d = build_daemon(parse_config(text), notifier=Notifier({}))
    tasks = [asyncio.create_task(p1.run()), asyncio.create_task(p2.run())]
    run = asyncio.create_task(d.run())
    min_sep = math.inf

    async def watch() -> None:
        nonlocal min_sep
        while True:
            if c2.silent:
                min_sep = min(min_sep, math.dist(c1.pos[:2], c2.pos[:2]))
            await asyncio.sleep(0.05)

    tasks.append(asyncio.create_task(watch()))
    try:
        await wait_for(lambda: c2.pos[0] > -45.0, 15.0)
        c2.silent = True  # link cut mid-flight, heading for c1's track
        cut_at = d.now()
        v2 = d.fleet.vehicles[2]
        await wait_for(lambda: v2.state.value == "lost", 8.0)
        # Braked (zero velocity) while stale, in case the link still carries setpoints, and
        # left alone once lost: position_stale_s 1 s, position_lost_s 5 s.
        assert cut_at + 1.0 < d.last_setpoint_s(2) <= cut_at + 5.0 + 0.2
        await asyncio.sleep(3.5)  # GUID_TIMEOUT 3 s after the cut, then braking from 10 m/s
        stopped = c2.pos.copy()
        await asyncio.sleep(1.0)
        assert math.dist(stopped, c2.pos) < 1.0  # the autopilot's own timeout stopped it
        # c1 kept flying past it: its detour round the lost vehicle's grown danger radius
        # takes 19-22 s from here on an idle machine.
        await wait_for(lambda: d.fleet.vehicles[1].arrived, DETOUR_ARRIVAL_WAIT_S)
        c2.silent = False  # the link returns: picked up again
        await wait_for(lambda: v2.arrived, 25.0)
    finally:
        d._stop.set()
        await asyncio.wait_for(run, 2.0)
        for t in tasks:
            t.cancel()
    assert 15.0 < min_sep < math.inf  # never inside its danger radius while it was cut off
    notes = [r for r in read_flight_log(tmp_path / "flight.jsonl")
             if r.get("event") == "link" and r["sysid"] == 2]
    states = [r["detail"].split(" (")[0] for r in notes]
    # The cut and the pickup, in order; on a loaded machine a telemetry gap of a second after
    # the pickup may add a stale blip later, which is not what this test is about.
    cut_and_pickup = ["healthy -> stale", "stale -> lost", "lost -> healthy"]
    assert any(states[i:i + 3] == cut_and_pickup for i in range(len(states) - 2)), states
