"""The daemon's mission downloads and re-tasking, sans-IO: a DaemonCore fed events, frames out."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from companion.config import parse_config
from companion.control import Refused
from companion.daemon import DaemonCore
from companion.geodesy import EnuFrame
from companion.mission.commands import retask_handlers
from companion.mission.service import reported_totals
from tests.configs import ORIGIN, header, obstacle, udpout

GUIDED = 4
FRAME = EnuFrame(ORIGIN)


def core_with(keys: str = "", daemon: dict[str, Any] | None = None) -> DaemonCore:
    text = header(daemon=daemon) + f"""
[[vehicle]]
system_id = 1
link = "{udpout(14551)}"
mission = "autopilot"
{keys}
""" + obstacle((200.0, 0.0), 20.0)
    return DaemonCore(parse_config(text, "c.toml"))


def fix(core: DaemonCore, enu: tuple[float, float, float], now: float) -> None:
    lat, lon, alt = FRAME.to_geodetic(np.array(enu))
    link = core.fleet.vehicles[1].link
    core.fleet.handle(mc.Heartbeat(1, 1, mc.MAV_AUTOPILOT_ARDUPILOTMEGA, 2, 0x81 | 0x08, GUIDED,
                                   4, True, "GUIDED"), now, link)
    core.fleet.handle(mc.GlobalPosition(1, 1, int(now * 1000), float(lat), float(lon),
                                        float(alt), enu[2], (0.0, 0.0, 0.0), None), now, link)


def wp(seq: int, e: float, n: float, command: int = 16, p1: float = 0.0,
       p2: float = 0.0) -> mc.MissionItem:
    lat, lon, _ = FRAME.to_geodetic(np.array([e, n, 0.0]))
    return mc.MissionItem(1, 1, mc.DAEMON_SYSTEM_ID, seq, 6, command, (p1, p2, 0.0, 0.0),
                          float(lat), float(lon), 20.0, 0)


HOME = wp(0, 0.0, 0.0)
PLAN = [HOME, wp(1, 50.0, 50.0, p1=3.0), wp(2, 0.0, 0.0, 178, 1.0, 4.0), wp(3, 100.0, 80.0),
        wp(4, 0.0, 120.0)]


def mission_requests(out: list[tuple[str, Any, bytes]]) -> list[Any]:
    rx = mavlink.MAVLink(None)
    msgs = [m for _, _, data in out for m in (rx.parse_buffer(data) or [])]
    return [m for m in msgs if m.get_type().startswith("MISSION")]


def serve(core: DaemonCore, items: list[mc.MissionItem], now: float,
          lose_first_item: bool = False) -> list[Any]:
    """Answer the daemon's requests as the autopilot would, tick by tick; every request seen."""
    link = core.fleet.vehicles[1].link
    seen: list[Any] = []
    lost = False
    for k in range(100):
        t = now + 0.1 * k
        fix(core, (0.0, 0.0, 20.0), t)
        for r in mission_requests(core.tick(t)):
            seen.append(r)
            if r.get_type() == "MISSION_REQUEST_LIST":
                core.missions.receive(mc.MissionCount(1, 1, mc.DAEMON_SYSTEM_ID, len(items), 0),
                                      t, link)
            elif r.get_type() == "MISSION_REQUEST_INT":
                if lose_first_item and not lost:
                    lost = True
                    continue
                core.missions.receive(items[r.seq], t, link)
            elif r.get_type() == "MISSION_ACK":
                return seen
    raise AssertionError(f"no MISSION_ACK: {[r.get_type() for r in seen]}")


def test_a_mission_is_downloaded_and_flown_from_its_first_leg(caplog: pytest.LogCaptureFixture) -> None:
    core = core_with()
    caplog.set_level(logging.INFO)
    fix(core, (0.0, 0.0, 20.0), 0.0)
    core.tick(0.0)
    goal_before = core.fleet.goals[0].copy()  # holding where it is
    assert np.allclose(goal_before, [0.0, 0.0, 20.0], atol=0.01)
    seen = serve(core, PLAN, 0.1, lose_first_item=True)
    kinds = [r.get_type() for r in seen]
    assert kinds[0] == "MISSION_REQUEST_LIST" and kinds[-1] == "MISSION_ACK"
    assert [r.seq for r in seen if r.get_type() == "MISSION_REQUEST_INT"] == [0, 0, 1, 2, 3, 4]
    assert np.allclose(core.fleet.goals[0], [50.0, 50.0, 20.0], atol=0.05)
    r = core.fleet.routes.routes[0]
    assert r is not None and r.source == "autopilot" and r.legs == 3
    assert r.hold_s.tolist() == [3.0, 0.0, 0.0] and np.isnan(r.speed_mps[0])
    assert r.speed_mps[1:].tolist() == [4.0, 4.0]
    assert "mission: 3 legs from the autopilot (items [1, 3, 4], 5 downloaded)" in caplog.text


def test_a_changed_total_downloads_again_keeping_the_target_meanwhile() -> None:
    core = core_with()
    fix(core, (0.0, 0.0, 20.0), 0.0)
    serve(core, PLAN, 0.0)
    link = core.fleet.vehicles[1].link
    # The same plan: ArduPilot's total leaves out the home item 0.
    core.missions.receive(mc.MissionCurrent(1, 1, 1, len(PLAN) - 1), 20.0, link)
    assert mission_requests(core.tick(20.0)) == []
    core.missions.receive(mc.MissionCurrent(1, 1, 1, 2), 20.1, link)
    out = mission_requests(core._take())
    assert [m.get_type() for m in out] == ["MISSION_REQUEST_LIST"]
    assert np.allclose(core.fleet.goals[0], [50.0, 50.0, 20.0], atol=0.05)  # kept meanwhile
    serve(core, [HOME, wp(1, -50.0, 30.0), wp(2, -80.0, 60.0)], 20.2)
    assert np.allclose(core.fleet.goals[0], [-50.0, 30.0, 20.0], atol=0.05)
    assert core.fleet.routes.leg_text(0) == "1/2"


def test_arducopters_total_without_home_is_the_same_plan_once_a_second() -> None:
    # ArduCopter SITL, three waypoints: a 4-item download (home + 3), MISSION_CURRENT total 3
    # at 1 Hz. Counting home in the total downloaded again every second and restarted leg 1.
    core = core_with()
    fix(core, (0.0, 0.0, 20.0), 0.0)
    plan = [HOME, wp(1, 50.0, 50.0), wp(2, 100.0, 80.0), wp(3, 0.0, 100.0)]
    serve(core, plan, 0.0)
    link = core.fleet.vehicles[1].link
    for k in range(10):
        core.missions.receive(mc.MissionCurrent(1, 1, 1, 3), 20.0 + k, link)
        assert mission_requests(core.tick(20.0 + k)) == []
    core.missions.receive(mc.MissionCurrent(1, 1, 1, 0), 31.0, link)  # cleared: home only
    assert [m.get_type() for m in mission_requests(core._take())] == ["MISSION_REQUEST_LIST"]
    serve(core, [], 31.1)  # ArduCopter after MISSION_CLEAR_ALL: 0 items, not even home
    for k in range(5):  # and its total 0 is that same empty plan: no download loop
        core.missions.receive(mc.MissionCurrent(1, 1, 1, 0), 32.0 + k, link)
        assert mission_requests(core.tick(32.0 + k)) == []


@pytest.mark.parametrize(("total", "home_item", "supported", "counts"), [
    (3, True, False, {4}), (3, False, False, {3}), (0, False, False, None), (0, True, False, None),
    (0, True, True, {0, 1}), (0, False, True, {0}), (0xFFFF, False, False, {0}),
    (0xFFFF, True, False, {0, 1})])
def test_reported_totals_read_the_field_as_mavlink_defines_it(
        total: int, home_item: bool, supported: bool, counts: set[int] | None) -> None:
    assert reported_totals(total, home_item=home_item, supported=supported) == counts


def test_a_point_inside_an_obstacle_refuses_the_mission(caplog: pytest.LogCaptureFixture) -> None:
    core = core_with()
    caplog.set_level(logging.INFO)
    fix(core, (0.0, 0.0, 20.0), 0.0)
    serve(core, [HOME, wp(1, 50.0, 0.0), wp(2, 195.0, 5.0)], 0.0)
    assert np.allclose(core.fleet.goals[0], [0.0, 0.0, 20.0], atol=0.05)
    assert "mission: refused: point 2 ([195.0, 5.0]): inside an obstacle; keeps its target" \
        in caplog.text


@pytest.mark.parametrize("policy", ["skip", "refuse"])
def test_an_item_it_cannot_fly_is_reported_once_then_skipped_or_refused(
        policy: str, caplog: pytest.LogCaptureFixture) -> None:
    core = core_with(daemon={"mission_unsupported": policy})
    caplog.set_level(logging.INFO)
    fix(core, (0.0, 0.0, 20.0), 0.0)
    plan = [HOME, wp(1, 50.0, 50.0), wp(2, 0.0, 0.0, 201), wp(3, 60.0, 90.0)]  # DO_SET_ROI
    serve(core, plan, 0.0)
    link = core.fleet.vehicles[1].link
    core.missions.receive(mc.MissionCurrent(1, 1, 1, 9), 30.0, link)
    serve(core, plan, 30.0)
    assert caplog.text.count("item 2 (command 201): command not supported") == 1
    if policy == "skip":
        assert core.fleet.routes.routes[0] is not None
        assert core.fleet.routes.routes[0].seqs == (1, 3)
    else:
        assert core.fleet.routes.routes[0] is None  # still holding where it was
        assert np.allclose(core.fleet.goals[0], [0.0, 0.0, 20.0], atol=0.05)


def test_retask_commands_refuse_with_a_reason_and_change_nothing() -> None:
    core = core_with('goal = { east_m = 100.0, north_m = 100.0, up_m = 20.0 }')
    h = retask_handlers(core)
    with pytest.raises(Refused, match="has no position yet"):
        h["hold"]({"vehicle": 1})
    fix(core, (0.0, 0.0, 20.0), 0.0)
    core.tick(0.0)
    before = core.fleet.goals.copy()
    bad: list[tuple[dict[str, Any], str]] = [
                      ({"vehicle": 7, "east_m": 1.0, "north_m": 1.0}, "unknown vehicle 7"),
                      ({"vehicle": "1", "east_m": 1.0, "north_m": 1.0}, "must be a vehicle id"),
                      ({"vehicle": 1, "east_m": 200.0, "north_m": 5.0}, "inside an obstacle"),
                      ({"vehicle": 1, "east_m": "x", "north_m": 5.0}, "expected a number"),
                      ({"vehicle": 1, "north_m": 5.0}, "east_m: is required")]
    for args, why in bad:
        with pytest.raises(Refused, match=why):
            h["goto"](args)
    with pytest.raises(Refused, match="expected at least one point"):
        h["route"]({"vehicle": 1, "points": []})
    with pytest.raises(Refused, match="no vehicle is on hold"):
        h["resume"]({})
    assert (core.fleet.goals == before).all() and core.fleet.routes.leg_text(0) == "1/1"
    assert h["goto"]({"vehicle": 1, "east_m": 30.0, "north_m": 40.0, "up_m": 25.0}) == \
        "sysid 1: goal [30.0, 40.0, 25.0] (leg 1/1)"
    assert core.fleet.goals[0].tolist() == [30.0, 40.0, 25.0]
    assert h["hold"]({"vehicle": 1}).startswith("sysid 1: holding at [0.0, 0.0, 20.0]")
    assert np.allclose(core.fleet.goals[0], [0.0, 0.0, 20.0], atol=0.01)
    assert h["resume"]({}) == "resumed sysid 1 (leg 1/1)"
    assert core.fleet.goals[0].tolist() == [30.0, 40.0, 25.0]


def test_sighup_downloads_again_and_status_shows_the_legs(tmp_path: Any) -> None:
    from companion.config import load_config

    path = tmp_path / "c.toml"
    path.write_text(header() + f"""
[[vehicle]]
system_id = 1
link = "{udpout(14551)}"
mission = "autopilot"
""")
    core = DaemonCore(load_config(path))
    fix(core, (0.0, 0.0, 20.0), 0.0)
    serve(core, PLAN, 0.0)
    assert core.status_line().endswith("; legs 1:1/3")
    core.reload()
    assert [m.get_type() for m in mission_requests(core._take())] == ["MISSION_REQUEST_LIST"]
    assert np.allclose(core.fleet.goals[0], [50.0, 50.0, 20.0], atol=0.05)  # kept meanwhile
    retask_handlers(core)["hold"]({"vehicle": 1})
    assert core.status_line().endswith("; legs 1:paused 1/3")
