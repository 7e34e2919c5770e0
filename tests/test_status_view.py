"""What `companion status`, the live map and /metrics show, from a DaemonCore fed events (no sockets)."""

from __future__ import annotations

import json
import math
from collections import Counter
from types import SimpleNamespace
from typing import cast

import numpy as np
import pytest
from prometheus_client import generate_latest

from companion import mavlink as mc
from companion.config import SwarmConfig, parse_config
from companion.daemon import DaemonCore
from companion.geodesy import EnuFrame
from companion.status.metrics import DaemonCollector, registry_for
from companion.status.view import SafetyWindow, SetpointRate, fleet_view, map_snapshot, status_result
from companion.swarm.codec import VehicleState
from companion.swarm.neighbours import NeighbourTable
from companion.swarm.node import SwarmNode
from tests.configs import ORIGIN, header, obstacle, udpout, vehicle

ARDUCOPTER_GUIDED = 4  # custom_mode


def core_with_two() -> DaemonCore:
    text = (header(daemon={"position_stale_s": 1.0, "position_lost_s": 5.0})
            + vehicle(1, udpout(14551), goal=(0.0, 100.0, 10.0))
            + vehicle(2, udpout(14552), goal=(50.0, 0.0, 10.0), keys={"name": "bravo"})
            + obstacle((20.0, 30.0), 5.0))
    return DaemonCore(parse_config(text, "c.toml"))


def fix(core: DaemonCore, sysid: int, enu: tuple[float, float, float], now: float) -> None:
    lat, lon, alt = EnuFrame(ORIGIN).to_geodetic(np.array(enu))
    link = core.fleet.vehicles[sysid].link
    core.fleet.handle(mc.Heartbeat(sysid, 1, mc.MAV_AUTOPILOT_ARDUPILOTMEGA, 2, 0x81 | 0x08,
                                   ARDUCOPTER_GUIDED, 4, True, "GUIDED"), now, link)
    core.fleet.handle(mc.GlobalPosition(sysid, 1, int(now * 1000), float(lat), float(lon), float(alt),
                                        enu[2], (0.0, 0.0, 0.0), None), now, link)


def test_view_reads_the_fleet_without_changing_it() -> None:
    core = core_with_two()
    fix(core, 1, (0.0, 40.0, 10.0), 1.0)
    core.fleet.update(1.0)
    before = core.fleet.travelled.copy(), core.fleet._counted_fixes.copy()
    view = fleet_view(core, 1.5)
    assert (core.fleet.travelled == before[0]).all() and (core.fleet._counted_fixes == before[1]).all()
    rates = SetpointRate()
    rates.sample(0.5, core.setpoints_by_slot)
    core.setpoints_by_slot[0] += 10  # ten setpoints to vehicle 1 in the second since
    result = status_result(fleet_view(core, 1.5), rates.rates_hz(fleet_view(core, 1.5)), {})
    json.dumps(result, allow_nan=False)  # the answer is JSON as it is (no NaN)
    one, two = result["vehicles"]
    assert (one["sysid"], one["state"], one["mode"], one["armed"], one["leg"]) == \
        (1, "healthy", "GUIDED", True, "1/1")
    assert one["north_m"] == pytest.approx(40.0, abs=0.01) and one["up_m"] == pytest.approx(10.0, abs=0.01)
    assert one["goal_distance_m"] == pytest.approx(60.0, abs=0.1)
    assert one["data_age_s"] == pytest.approx(0.5)
    assert one["setpoint_hz"] == pytest.approx(10.0)
    assert one["lat_deg"] == pytest.approx(ORIGIN.lat_deg + 40.0 / 6356752.0 * 180 / math.pi, abs=2e-6)
    # Vehicle 2 has not been heard: listed, with nothing made up.
    assert (two["name"], two["state"], two["mode"], two["armed"]) == ("bravo", "connecting", "", False)
    assert two["east_m"] is None and two["goal_distance_m"] is None and two["data_age_s"] is None
    assert view.has_pos.tolist() == [True, False]


def test_map_frame_columns_and_geometry() -> None:
    core = core_with_two()
    fix(core, 1, (0.0, 40.0, 10.0), 1.0)
    fix(core, 2, (12.345, -3.0, 10.0), 1.0)
    core.fleet.update(1.0)
    core._prev["yield"] = {2}
    core._prev["escape"] = {1}
    frame = map_snapshot(fleet_view(core, 1.25))
    v = frame["vehicles"]
    assert v["id"] == [1, 2] and v["has_pos"] == [True, True]
    assert v["east_cm"][1] in (1234, 1235)  # 12.345 m to the centimetre
    assert v["north_cm"] == [4000, -300] and v["up_cm"] == [1000, 1000]
    assert v["goal_east_cm"] == [0, 5000] and v["goal_north_cm"] == [10000, 0]
    assert v["age_ms"] == [250, 250]
    assert v["yielding"] == [False, True] and v["escaping"] == [True, False]
    assert [frame["links"][k] for k in v["link"]] == ["udpout:127.0.0.1:14551", "udpout:127.0.0.1:14552"]
    assert frame["obstacles"] == [{"name": "", "center": [20.0, 30.0], "danger_radius_m": 5.0}]
    assert frame["traffic"] == [] and frame["polygons"] == [] and frame["fence"] == []
    assert all(isinstance(x, int) for k in ("east_cm", "lat_e7", "age_ms") for x in v[k])


def test_swarm_neighbours_are_traffic() -> None:
    core = core_with_two()
    frame = EnuFrame(ORIGIN)
    table = NeighbourTable(core.cfg.planner, SwarmConfig(), frame, [1, 2], 10.0)
    lat, lon, alt = frame.to_geodetic(np.array([300.0, -20.0, 15.0]))
    table.update(VehicleState(7, 0, 1, float(lat), float(lon), float(alt), (0.0, 0.0, 0.0), 0.0,
                              ORIGIN, "flying"), 0.0)
    core.swarm = cast(SwarmNode, SimpleNamespace(table=table))
    [t] = map_snapshot(fleet_view(core, 1.0))["traffic"]
    assert (t["id"], t["label"], t["online"]) == (7, "swarm 7", True)
    assert (t["e"], t["n"], t["u"]) == pytest.approx((300.0, -20.0, 15.0), abs=0.01)


def scrape(collector: DaemonCollector) -> dict[str, float]:
    text = generate_latest(registry_for(collector)).decode()
    out = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.rsplit(" ", 1)
            out[name] = float(value)
    return out


def test_metrics_from_the_daemons_counters() -> None:
    core = core_with_two()
    fix(core, 1, (0.0, 40.0, 10.0), 1.0)
    fix(core, 2, (30.0, 40.0, 10.0), 1.0)
    core.fleet.update(1.0)
    core.fleet.rejected["position_out_of_order"] += 3
    core.tick_s.extend([0.004, 0.030, 0.150])
    core.ticks, core.overruns, core.setpoints_sent = 3, 1, 42
    core._commanded_t[:] = [0.9, -np.inf]
    window = SafetyWindow(60.0)
    view = fleet_view(core, 1.0)
    window.sample(view, np.array([[0.0, 60.0]]), np.array([5.0]))
    c = DaemonCollector(core, window, 60.0, lambda: 1.2)
    m = scrape(c)
    assert m["companion_tick_seconds_count"] == 3 and m["companion_tick_seconds_sum"] == pytest.approx(0.184)
    assert m['companion_tick_seconds_bucket{le="0.005"}'] == 1
    assert m['companion_tick_seconds_bucket{le="0.05"}'] == 2
    assert m['companion_tick_seconds_bucket{le="+Inf"}'] == 3
    assert (m["companion_ticks_total"], m["companion_tick_overruns_total"]) == (3, 1)
    assert m['companion_vehicles{state="healthy"}'] == 2 and m['companion_vehicles{state="lost"}'] == 0
    assert m["companion_vehicles_commanded"] == 1  # vehicle 1, 0.3 s ago
    assert m["companion_setpoints_sent_total"] == 42
    assert m['companion_rejected_messages_total{reason="position_out_of_order"}'] == 3
    assert m["companion_min_separation_meters"] == pytest.approx(30.0, abs=0.01)
    assert m["companion_min_obstacle_clearance_meters"] == pytest.approx(15.0, abs=0.01)
    assert not any(k.startswith("companion_swarm") for k in m)
    # The next scrape adds only the ticks run since.
    core.tick_s.append(0.001)
    core.ticks = 4
    m = scrape(c)
    assert m["companion_tick_seconds_count"] == 4 and m['companion_tick_seconds_bucket{le="0.001"}'] == 1


def test_swarm_metrics() -> None:
    core = core_with_two()
    frame = EnuFrame(ORIGIN)
    table = NeighbourTable(core.cfg.planner, SwarmConfig(), frame, [1, 2], 10.0)
    lat, lon, alt = frame.to_geodetic(np.array([300.0, -20.0, 15.0]))
    for sysid in (7, 8):
        table.update(VehicleState(sysid, 0, 1, float(lat), float(lon), float(alt), (0.0, 0.0, 0.0),
                                  0.0, ORIGIN, "flying"), 0.0)
    client = SimpleNamespace(connected=True, published=120, dropped=2)
    validator = SimpleNamespace(accepted=118, rejected=Counter({"replay": 4, "sysid_mismatch": 1}))
    commands = SimpleNamespace(answered=3, rejected=Counter({"not_json": 1}))
    core.swarm = cast(SwarmNode, SimpleNamespace(table=table, client=client, validator=validator,
                                                 braking={1}, commands=commands))
    m = scrape(DaemonCollector(core, None, 60.0, lambda: 0.0))
    assert (m["companion_swarm_connected"], m["companion_swarm_neighbours"]) == (1, 2)
    assert m["companion_swarm_braking_vehicles"] == 1
    assert m["companion_swarm_states_published_total"] == 120
    assert m["companion_swarm_states_dropped_total"] == 2
    assert m["companion_swarm_states_accepted_total"] == 118
    assert m['companion_swarm_states_rejected_total{reason="replay"}'] == 4
    assert m["companion_swarm_commands_answered_total"] == 3
    assert m['companion_swarm_commands_refused_total{reason="not_json"}'] == 1
    assert "companion_min_separation_meters" not in m  # metrics without a safety window


def test_map_frame_draws_the_planners_polygons_and_fence() -> None:
    text = (header()
            + vehicle(1, udpout(14551), start=(50.0, 50.0, 0.0), goal=(150.0, 50.0, 10.0))
            + '[[obstacle]]\nname = "barn"\npolygon = [{ east_m = 90.0, north_m = 20.0 }, '
              '{ east_m = 110.0, north_m = 20.0 }, { east_m = 110.0, north_m = 30.0 }]\n'
            + "[fence]\ncenter = { east_m = 100.0, north_m = 50.0 }\nradius_m = 300.0\n")
    core = DaemonCore(parse_config(text, "c.toml"))
    assert map_snapshot(fleet_view(core, 0.0))["fence"] == []  # no planner before the first fix
    fix(core, 1, (50.0, 50.0, 10.0), 1.0)
    core.tick(1.0)
    frame = map_snapshot(fleet_view(core, 1.0))
    assert frame["polygons"] == [{"name": "barn", "points": [[90.0, 20.0], [110.0, 20.0], [110.0, 30.0]]}]
    (fence,) = frame["fence"]
    ring = np.array(fence["points"])
    assert fence["kind"] == "inclusion" and ring.shape == (64, 2)
    assert np.hypot(ring[:, 0] - 100.0, ring[:, 1] - 50.0) == pytest.approx(300.0, abs=0.01)
    json.dumps(frame, allow_nan=False)
def _adsb_frame(sysid: int, enu: tuple[float, float, float]) -> bytes:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    lat, lon, alt = EnuFrame(ORIGIN).to_geodetic(np.array(enu))
    v = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    data: bytes = v.adsb_vehicle_encode(0xABC123, round(float(lat) * 1e7), round(float(lon) * 1e7),
                                        1, round(float(alt) * 1e3), 9000, 6000, 0, b"N123AB", 1, 0,
                                        0x1F, 1200).pack(v)
    return data


def test_adsb_aircraft_heard_by_our_vehicle_is_traffic_and_logged(tmp_path: object) -> None:
    from pathlib import Path

    from companion.flightlog import FlightLog, read_flight_log

    core = core_with_two()
    path = Path(str(tmp_path)) / "f.jsonl"
    core.flight_log = FlightLog(path)
    fix(core, 1, (0.0, 40.0, 10.0), 1.0)
    link = core.fleet.vehicles[1].link
    # The same aircraft from vehicle 1, and from a system id we do not fly (refused).
    core.receive(link, ("127.0.0.1", 14551), _adsb_frame(1, (-900.0, 100.0, 10.0)), 1.0)
    core.receive(link, ("127.0.0.1", 14551), _adsb_frame(9, (-900.0, 100.0, 10.0)), 1.0)
    assert core.fleet.rejected["adsb_unknown_sysid"] == 1
    frame = map_snapshot(fleet_view(core, 2.0))
    [t] = frame["traffic"]
    assert (t["id"], t["label"], t["kind"]) == (0xABC123, "ADS-B ABC123 N123AB", "adsb")
    # Dead-reckoned a second on at 60 m/s east.
    assert (t["e"], t["n"], t["u"]) == pytest.approx((-840.0, 100.0, 10.0), abs=0.5)
    assert map_snapshot(fleet_view(core, 20.0))["traffic"] == []  # stale: not shown
    core.flight_log.close()
    recs = [r for r in read_flight_log(path) if r.get("type") == "traffic"]
    assert len(recs) == 1 and recs[0]["icao"] == 0xABC123 and recs[0]["sysid"] == 1
    assert recs[0]["enu"] == pytest.approx([-900.0, 100.0, 10.0], abs=0.5)
