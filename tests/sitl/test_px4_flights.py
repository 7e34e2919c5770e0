"""Real PX4 SITL (SIH quadrotor) flown by the real daemon, judged on PX4's own positions."""

from __future__ import annotations

import math
import time
from typing import Any

from tests.sitl import upload
from tests.sitl.autopilots import PX4_HOME, offset_home
from tests.sitl.common import (
    ARRIVAL_M,
    DANGER_RADIUS_M,
    FLIGHT_TIMEOUT_S,
    TAKEOFF_ALT_M,
    daemon_block,
    fly_to_goals,
    homes,
    origin_block,
)
from tests.sitl.flight import Flight, vehicle_block
from tests.sitl.judge import waypoint_times

PX4_OFFBOARD = 6 << 16  # custom_mode: main mode 6
PX4_HOLD = (4 << 16) | (3 << 24)  # AUTO (4), sub mode LOITER (3): "Hold"


YIELD_TIE_M = 1.0  # the planner's yield_tie_m
MUTUAL_YIELD_M = 30.0  # both give way only closer than this (mutual_yield_distance_m is 20 m)


def algorithm1_violations(steps: list[dict[str, Any]]) -> list[tuple[float, list[float]]]:
    """Ticks where the UAV that gave way was not the one with the shorter travelled distance.

    Algorithm 1: of two UAVs in conflict only the one that has travelled less yields (a tie
    within yield_tie_m either way); both may yield once closer than the mutual distance.
    """
    out = []
    for r in steps:
        vs = r["vehicles"]
        if len(vs) != 2:
            continue
        a, b = vs
        d = math.dist(a["pos"][:2], b["pos"][:2])
        if a["yield"] and b["yield"]:
            if d >= MUTUAL_YIELD_M + 5.0:  # the time rule may add a few metres
                out.append((r["t"], [a["travelled"], b["travelled"]]))
        elif a["yield"] or b["yield"]:
            y, o = (a, b) if a["yield"] else (b, a)
            if y["travelled"] > o["travelled"] + YIELD_TIE_M:
                out.append((r["t"], [y["travelled"], o["travelled"]]))
    return out


def test_two_px4_cross_head_on() -> None:
    starts = [(-100.0, 0.0), (100.0, 5.0)]
    goals = [(100.0, 0.0), (-100.0, 5.0)]
    with Flight("px4-crossing") as f:
        aps = [f.px4(i, h) for i, h in enumerate(homes(PX4_HOME, starts))]
        x = fly_to_goals(f, aps, goals, PX4_HOME)
        f.report({"autopilot": "PX4", **x.row, "clearance_m": None})
        yields = {e["sysid"] for e in f.events("yield")}
        wrong = algorithm1_violations(f.records("step"))
        assert x.rc == 0, f.daemon_output()[-2000:]
        assert x.all_arrived, x.misses
        assert x.row["entries"] == 0 and x.row["min_separation_m"] > DANGER_RADIUS_M, x.row
        assert yields and not wrong, (yields, wrong[:5])


def test_px4_mission_uploaded_and_flown_leg_by_leg() -> None:
    wps = [(60.0, 0.0), (60.0, 80.0), (0.0, 80.0)]
    with Flight("px4-mission") as f:
        ap = f.px4(0, PX4_HOME)
        items = []
        for e, n in wps:
            lat, lon, _ = offset_home(PX4_HOME, e, n)
            items.append(upload.Item(upload.MAV_CMD_NAV_WAYPOINT, lat, lon, TAKEOFF_ALT_M))
        asked: list[str] = []
        # Uploaded on the monitor's socket: PX4's GCS link keeps the first address it heard.
        f.monitor(ap, prepare=lambda conn: asked.extend(upload.upload(conn, ap.sysid, items)))
        cfg = origin_block(PX4_HOME) + daemon_block(f)
        cfg += vehicle_block(ap.sysid, ap.daemon_link, mission='"autopilot"')
        f.start_daemon(cfg)
        rc = f.wait_daemon(FLIGHT_TIMEOUT_S)
        track = f.tracks(PX4_HOME)[0].airborne(5.0)
        passed = waypoint_times(track, wps, ARRIVAL_M)
        f.report({"autopilot": "PX4", "vehicles": 1, "arrived": int(all(p is not None for p in passed)),
                  "min_separation_m": None, "clearance_m": None, "entries": 0})
        legs = [e["detail"] for e in f.events("leg")]
        changed = [e for e in f.events("mission") if "changed on the autopilot" in str(e["detail"])]
        assert set(asked) == {"MISSION_REQUEST_INT"}, asked  # PX4 asks with the _INT form
        assert rc == 0, f.daemon_output()[-2000:]
        assert not changed, changed[:3]
        assert legs == ["1/3", "2/3", "3/3"], legs
        assert all(p is not None for p in passed), passed


def test_px4_daemon_stopped_mid_flight_hands_offboard_over_to_hold() -> None:
    with Flight("px4-stop-hold") as f:
        ap = f.px4(0, PX4_HOME)
        cfg = origin_block(PX4_HOME) + daemon_block(f, exit_when_arrived="false")
        cfg += vehicle_block(ap.sysid, ap.daemon_link, (400.0, 0.0, TAKEOFF_ALT_M))
        f.start_daemon(cfg)
        m = f.monitor(ap)
        f.wait_for(m, lambda m: bool(m.samples) and math.hypot(*m.samples[-1].vel_ned[:2]) > 5.0,
                   120.0, "cruise")
        assert m.modes[-1][1] == PX4_OFFBOARD, m.modes[-3:]
        t_stop = time.time()
        rc = f.stop_daemon()
        f.wait_for(m, lambda m: m.modes[-1][1] == PX4_HOLD, 10.0, "Hold after the daemon stopped")
        f.wait_for(m, lambda m: math.hypot(*m.samples[-1].vel_ned[:2]) < 0.5, 20.0, "hover")
        f.report({"autopilot": "PX4", "vehicles": 1, "arrived": None,
                  "min_separation_m": None, "clearance_m": None, "entries": 0})
        after = [(mode, armed) for t, mode, armed in m.modes if t > t_stop]
        assert rc == 0, f.daemon_output()[-2000:]
        assert after == [(PX4_HOLD, True)], after  # Hold in the air: not landed, not disarmed
        assert [e["detail"] for e in f.events("stop")] == ["braked [1]"], f.events("stop")
