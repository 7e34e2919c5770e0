"""Missions on the whole stack: uploaded to `sitl-stub` with pymavlink, flown by `companion run`.

Two vehicles whose missions cross (3 waypoints each, a 5 s hold at the first, a speed change
after it) and a fence (a circle inclusion zone, a polygon exclusion zone) are uploaded to the
stub over UDP with pymavlink as a ground station would, before the daemon starts; the daemon
downloads both, flies the missions in order with avoidance and keeps the fence. The stub's
truth log is the judge: the order of the waypoints, the hold, the speed, no danger entry.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from companion.config import parse_config
from companion.demo import free_udp_ports, stack_config, tracks_from_truth
from companion.flightlog import read_flight_log
from companion.geodesy import EnuFrame
from companion.plot import legs_from_log
from companion.report import compute_report
from companion.scenario import scenario_of
from sitl_stub.truth import read_truth_log
from tests.configs import ORIGIN
from tests.harness import Stack

pytestmark = pytest.mark.integration

BIN = Path(sys.executable).parent  # the console scripts of this environment
FLIGHT_TIMEOUT_S = 240.0  # both routes flown, with the hold, well inside this
UPLOAD_TIMEOUT_S = 10.0
HOLD_S = 5.0
SPEED_MPS = 4.0
ALT_M = 20.0
STARTS = {1: (0.0, 0.0), 2: (140.0, 0.0)}
# The second legs cross at (70, 70).
WAYPOINTS = {1: [(40.0, 40.0), (100.0, 100.0), (140.0, 140.0)],
             2: [(100.0, 40.0), (40.0, 100.0), (0.0, 140.0)]}
FENCE_CENTER, FENCE_RADIUS_M = (70.0, 70.0), 300.0
EXCLUSION = [(200.0, -60.0), (230.0, -60.0), (230.0, -30.0), (200.0, -30.0)]
REACHED_M = 3.0  # a waypoint counts as passed within this (the acceptance is the planner's 2 m)

CONFIG = f"""
[origin]
lat_deg = {ORIGIN.lat_deg}
lon_deg = {ORIGIN.lon_deg}
alt_m = {ORIGIN.alt_m}

[fence]
source = "autopilot"
""" + "".join(f"""
[[vehicle]]
system_id = {k}
link = "udpout:127.0.0.1:1"
mission = "autopilot"
start = {{ east_m = {e}, north_m = {n}, up_m = 0.0 }}
""" for k, (e, n) in STARTS.items())


def _e7(frame: EnuFrame, e: float, n: float) -> tuple[int, int]:
    lat, lon, _ = frame.to_geodetic(np.array([e, n, 0.0]))
    return round(float(lat) * 1e7), round(float(lon) * 1e7)


def mission_items(k: int, frame: EnuFrame) -> list[tuple[Any, ...]]:
    """ArduPilot's layout: item 0 home, then wp1 (hold), DO_CHANGE_SPEED, wp2, wp3."""
    x0, y0 = _e7(frame, *STARTS[k])
    out: list[tuple[Any, ...]] = [(0, 0, 16, 0.0, 0.0, x0, y0, ORIGIN.alt_m)]
    w = WAYPOINTS[k]
    out.append((1, 6, 16, HOLD_S, 0.0, *_e7(frame, *w[0]), ALT_M))
    out.append((2, 6, 178, 1.0, SPEED_MPS, 0, 0, 0.0))
    out.append((3, 6, 16, 0.0, 0.0, *_e7(frame, *w[1]), ALT_M))
    out.append((4, 6, 16, 0.0, 0.0, *_e7(frame, *w[2]), ALT_M))
    return out


def fence_items(frame: EnuFrame) -> list[tuple[Any, ...]]:
    """A circle inclusion zone and a four-vertex polygon exclusion zone."""
    out: list[tuple[Any, ...]] = [(0, 0, 5003, FENCE_RADIUS_M, 0.0, *_e7(frame, *FENCE_CENTER), 0.0)]
    out += [(1 + j, 0, 5002, 4.0, 0.0, *_e7(frame, *p), 0.0) for j, p in enumerate(EXCLUSION)]
    return out


def upload(port: int, sysid: int, items: list[tuple[Any, ...]], mission_type: int) -> None:
    """Upload as a ground station with pymavlink: MISSION_COUNT, answer each request, ACK."""
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                   source_component=190)
    try:
        m.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert m.wait_heartbeat(timeout=5), "no heartbeat from the stub"
        m.mav.mission_count_send(sysid, 1, len(items), mission_type)
        deadline = time.monotonic() + UPLOAD_TIMEOUT_S
        while time.monotonic() < deadline:
            msg = m.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                               blocking=True, timeout=1.0)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                assert msg.type == 0, f"upload refused: {msg}"
                return
            seq, frame, cmd, p1, p2, x, y, z = items[msg.seq]
            m.mav.mission_item_int_send(sysid, 1, seq, frame, cmd, 0, 1, p1, p2, 0.0, 0.0,
                                        x, y, z, mission_type)
        raise AssertionError("upload: no MISSION_ACK")
    finally:
        m.close()


def fly(tmp: Path) -> tuple[Path, list[dict[str, Any]], str]:
    ports = free_udp_ports(len(STARTS))
    cfg_path = tmp / "missions.toml"
    cfg_path.write_text(stack_config(CONFIG, ports, tmp / "flight.jsonl"))
    frame = EnuFrame(ORIGIN)
    with Stack(tmp, cfg_path) as stack:
        stack.start_stub(len(STARTS))
        for (k, _), port in zip(STARTS.items(), ports, strict=True):
            upload(port, k, mission_items(k, frame), 0)
            upload(port, k, fence_items(frame), 1)
        stack.run_daemon(FLIGHT_TIMEOUT_S)
    truth = stack.truth
    return truth, list(read_flight_log(tmp / "flight.jsonl")), (tmp / "stub.log").read_text()


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]], str]:
    return fly(tmp_path_factory.mktemp("missions"))


def test_the_downloaded_missions_are_flown_in_order_with_the_hold_and_the_speed(
        flight: tuple[Path, list[dict[str, Any]], str]) -> None:
    truth_path, records, _ = flight
    events = [r for r in records if r["type"] == "event"]
    for k in STARTS:
        got = [e["detail"] for e in events if e["id"] == k and e["event"] == "mission"]
        assert any(d.startswith("3 legs from the autopilot (items [1, 3, 4]") for d in got), got
        legs = [e for e in events if e["id"] == k and e["event"] == "leg"]
        assert [e["detail"] for e in legs] == ["1/3", "2/3", "3/3"], legs
        (hold,) = [e for e in events if e["id"] == k and e["event"] == "hold"]
        assert hold["detail"] == f"{HOLD_S:g} s at leg 1 of 3"
        # Held for HOLD_S by the daemon's clock (to the tick), then on to leg 2.
        assert HOLD_S <= legs[1]["t"] - hold["t"] <= HOLD_S + 0.25, (hold, legs[1])
    truth = read_truth_log(truth_path)
    for k, wps in WAYPOINTS.items():
        tr = truth[k]
        d = [np.hypot(tr.enu[:, 0] - e, tr.enu[:, 1] - n) for e, n in wps]
        first = [int(np.flatnonzero(di <= REACHED_M)[0]) for di in d]  # IndexError: never reached
        assert first[0] < first[1] < first[2], (k, first)
        # The hold on the truth: near the first waypoint for HOLD_S at least once reached
        # (it comes in slowly from REACHED_M to the acceptance radius first).
        near = d[0][first[0]:] <= REACHED_M + 2.0
        stay_end = first[0] + (int(np.argmin(near)) if not near.all() else len(near))
        stayed = tr.t[stay_end - 1] - tr.t[first[0]]
        assert stayed >= HOLD_S, (k, stayed)
        # DO_CHANGE_SPEED: the legs after it are flown at SPEED_MPS at most.
        speed = np.hypot(tr.vel[stay_end:first[2], 0], tr.vel[stay_end:first[2], 1])
        assert float(np.percentile(speed, 99)) <= SPEED_MPS + 0.3, (k, speed.max())
        before = np.hypot(tr.vel[:first[0], 0], tr.vel[:first[0], 1])
        assert before.max() > SPEED_MPS + 1.0  # faster before the change: the change did it


def test_no_danger_entry_and_the_fence_is_kept(
        flight: tuple[Path, list[dict[str, Any]], str]) -> None:
    truth_path, records, stub_log = flight
    cfg = parse_config(CONFIG, "missions.toml")
    sc = scenario_of(cfg)
    goals = np.array([[*WAYPOINTS[k][-1], ALT_M] for k in STARTS])
    sc = dataclasses.replace(sc, goals=goals)
    rep = compute_report(tracks_from_truth(read_truth_log(truth_path), sc), cfg.planner,
                         sc.obstacles, shapes=sc.shapes)
    s = rep["system"]
    assert s["danger_entries"] == 0, s
    assert s["min_separation_m"] > cfg.planner.danger_radius_m, s
    assert "danger:" not in stub_log
    fence = [r["detail"] for r in records if r["type"] == "event" and r["event"] == "fence"]
    assert fence and fence[0] == "kept from the autopilot: inclusion circle, 1 exclusion zone(s) " \
        "(5 items)", fence
    arrived = {r["id"] for r in records if r["type"] == "event" and r["event"] == "arrived"}
    assert arrived == set(STARTS)
    assert math.isfinite(s["min_separation_m"])



def test_the_flight_log_has_the_legs_and_the_plot_marks_them(
        flight: tuple[Path, list[dict[str, Any]], str], tmp_path: Path) -> None:
    truth_path, records, _ = flight
    legs = [r for r in records if r["type"] == "legs"]
    got = {r["id"]: (r["source"], [p[:2] for p in r["points"]], r["seq"], r["hold_s"])
           for r in legs}
    for k, wps in WAYPOINTS.items():
        src, pts, seq, hold = got[k]
        assert src == "autopilot" and seq == [1, 3, 4] and hold == [HOLD_S, 0.0, 0.0]
        assert np.allclose(pts, wps, atol=0.05)
    log = truth_path.parent / "flight.jsonl"
    assert {k: len(v) for k, v in legs_from_log(log).items()} == {1: 1, 2: 1}
    out = tmp_path / "plot.png"
    r = subprocess.run([str(BIN / "companion"), "plot", str(log), "-o", str(out)], check=False,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
