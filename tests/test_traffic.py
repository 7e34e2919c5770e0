"""Pure tier: ADSB_VEHICLE decoding, the traffic tracker and the planner's traffic and layers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import mavlink as mc
from companion.apf.traffic_exits import timed_clear, timed_miss, traffic_exits, traffic_waits
from companion.config import PlannerConfig, TrafficConfig, parse_config
from companion.mavlink import AdsbVehicle, MavlinkPeer, adsb_event
from companion.planner import FleetInput, Obstacles, Planner
from companion.report import Tracks, compute_report
from companion.traffic import (
    TrafficTracker,
    TrafficTracks,
    closest_approach,
    report_of,
    segment_clearance,
    tracks_of,
)

# Literal frames (made once with pymavlink 2.4.50's encoder, checked in as hex).
# sys 3: ICAO 0xABC123 at -35.363261, 149.16523, 604 m geometric, heading 90 deg, 60 m/s,
# climbing -1.5 m/s, "N123AB", light, tslc 2 s, flags 0x1f (all valid + callsign), squawk 1200.
ADSB_FULL = bytes.fromhex(
    "fd260000000301f6000023c1ab009efeebeacccee85860370900282370176aff1f00b004014e313233414200"
    "00000102ef71"
)
# The same aircraft fields under ICAO 0x00C0FE, but only the position flag set (0x01).
ADSB_POSITION_ONLY = bytes.fromhex(
    "fd250000010301f60000fec000009efeebeacccee85860370900282370176aff0100b00401000000000000"
    "000000012b58"
)
EXPECTED_FULL = AdsbVehicle(3, 1, 0xABC123, -35.363261, 149.16523, 604.0, math.radians(90.0),
                            60.0, -1.5, "N123AB", 1, 2, 0x1F, 1200)


def _same(a: AdsbVehicle, b: AdsbVehicle) -> None:
    assert (a.sysid, a.compid, a.icao, a.callsign, a.emitter_type, a.tslc_s, a.flags, a.squawk) \
        == (b.sysid, b.compid, b.icao, b.callsign, b.emitter_type, b.tslc_s, b.flags, b.squawk)
    for x, y in ((a.lat_deg, b.lat_deg), (a.lon_deg, b.lon_deg), (a.alt_m, b.alt_m),
                 (a.heading_rad, b.heading_rad), (a.speed_h_mps, b.speed_h_mps),
                 (a.climb_mps, b.climb_mps)):
        assert (x is None) == (y is None)
        if x is not None and y is not None:
            assert x == pytest.approx(y, abs=1e-7)


def test_adsb_vehicle_is_a_wanted_id() -> None:
    assert mc.MSG_ADSB_VEHICLE in mc.WANTED_IDS


def test_adsb_frame_decodes_whole_and_byte_by_byte() -> None:
    whole = MavlinkPeer().receive(ADSB_FULL + ADSB_POSITION_ONLY)
    p = MavlinkPeer()
    split: list[mc.Event] = []
    for i in range(len(ADSB_FULL + ADSB_POSITION_ONLY)):
        split += p.receive((ADSB_FULL + ADSB_POSITION_ONLY)[i:i + 1])
    for evs in (whole, split):
        assert len(evs) == 2
        assert isinstance(evs[0], AdsbVehicle) and isinstance(evs[1], AdsbVehicle)
        _same(evs[0], EXPECTED_FULL)
        # Invalid-flag fields are ignored: only the position is kept.
        pos_only = evs[1]
        assert pos_only.icao == 0x00C0FE
        assert pos_only.lat_deg == pytest.approx(-35.363261)
        assert (pos_only.alt_m, pos_only.heading_rad, pos_only.speed_h_mps,
                pos_only.climb_mps) == (None, None, None, None)


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"icao": 0}, "adsb_icao_range"),
        ({"icao": 0x1000000}, "adsb_icao_range"),
        ({"flags": 0x0E}, "adsb_no_position"),
        ({"lat_e7": 910_000_000}, "adsb_latlon_range"),
        ({"alt_mm": 200_000_000}, "adsb_alt_range"),
        ({"heading_cdeg": 36000}, "adsb_heading_range"),
        ({"hor_cms": 65535}, "adsb_speed_range"),
    ],
)
def test_hostile_adsb_values_are_rejected_with_a_reason(kwargs: dict[str, int], reason: str) -> None:
    f: dict[str, int] = {"icao": 0xABC123, "lat_e7": -353632610, "lon_e7": 1491652300,
                         "alt_mm": 604000, "heading_cdeg": 9000, "hor_cms": 6000, "ver_cms": 0,
                         "flags": 0x0F}
    f.update(kwargs)
    with pytest.raises(mc.RejectedError) as e:
        adsb_event(3, 1, f["icao"], f["lat_e7"], f["lon_e7"], f["alt_mm"], f["heading_cdeg"],
                   f["hor_cms"], f["ver_cms"], b"", 0, 0, f["flags"], 0)
    assert e.value.reason == reason


def test_hostile_adsb_frame_is_counted_not_raised() -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    v = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    bad = v.adsb_vehicle_encode(0, 0, 0, 1, 0, 0, 0, 0, b"", 0, 0, 0x0F, 0).pack(v)
    p = MavlinkPeer()
    assert p.receive(bad + ADSB_FULL)[0].icao == 0xABC123  # type: ignore[union-attr]
    assert p.counters.rejected["adsb_icao_range"] == 1


# -- the tracker ----------------------------------------------------------------------------

def _ev(icao: int = 0xABC123, tslc: int = 0, sysid: int = 1, alt: float | None = 30.0) -> AdsbVehicle:
    return AdsbVehicle(sysid, 1, icao, 0.0, 0.0, alt, math.radians(90.0), 60.0, 0.0, "X", 1,
                       tslc, 0x0F, 0)


def test_the_same_aircraft_on_two_links_is_one_track() -> None:
    tr = TrafficTracker(TrafficConfig())
    assert tr.report(_ev(sysid=1), np.array([0.0, 0.0, 30.0]), 10.0, "a")
    # The same hearing through another vehicle: a duplicate, not a second aircraft.
    assert not tr.report(_ev(sysid=2), np.array([0.0, 0.0, 30.0]), 10.0, "b")
    # An older hearing (tslc 3 s) arriving later: still a duplicate.
    assert not tr.report(_ev(sysid=2, tslc=3), np.array([-120.0, 0.0, 30.0]), 11.0, "b")
    assert tr.duplicates == 2
    t = tr.tracks(10.0)
    assert t.k == 1 and len(tr) == 1
    assert tr.snapshot()[0]["links"] == ["a", "b"]


def test_a_track_is_dead_reckoned_and_goes_stale() -> None:
    cfg = TrafficConfig(timeout_s=5.0)
    tr = TrafficTracker(cfg)
    tr.report(_ev(tslc=1), np.array([100.0, 0.0, 30.0]), 10.0)  # heard at 9 s
    t = tr.tracks(12.0)
    # 3 s since contact at 60 m/s east.
    np.testing.assert_allclose(t.pos[0], [280.0, 0.0, 30.0], atol=1e-9)
    np.testing.assert_allclose(t.vel[0], [60.0, 0.0, 0.0], atol=1e-9)
    assert (t.horizon_s, t.protect_h_m, t.protect_v_m) == (90.0, 300.0, 100.0)
    assert tr.tracks(14.0).k == 1
    assert tr.tracks(14.1).k == 0  # 5.1 s since contact: dropped
    assert tr.expire(20.0) == []


def test_tslc_alone_can_make_a_report_stale() -> None:
    tr = TrafficTracker(TrafficConfig(timeout_s=5.0))
    tr.report(_ev(tslc=6), np.zeros(3), 10.0)
    assert tr.tracks(10.0).k == 0


def test_report_without_altitude_keeps_the_last_height_or_is_at_every_height() -> None:
    tr = TrafficTracker(TrafficConfig())
    tr.report(_ev(alt=None), np.array([0.0, 0.0, 0.0]), 1.0)
    assert math.isnan(tr.tracks(1.0).pos[0, 2])
    tr2 = TrafficTracker(TrafficConfig())
    tr2.report(_ev(), np.array([0.0, 0.0, 30.0]), 1.0)
    tr2.report(_ev(alt=None), np.array([60.0, 0.0, 0.0]), 2.0)
    assert tr2.tracks(2.0).pos[0, 2] == pytest.approx(30.0)


def test_threats_are_reported_once_with_their_closest_approach() -> None:
    cfg = TrafficConfig()
    tr = TrafficTracker(cfg)
    tracks = tracks_of(cfg, np.array([7]), np.array([[-1000.0, 0.0, 30.0]]),
                       np.array([[60.0, 0.0, 0.0]]))
    ids = np.array([1, 2])
    pos = np.array([[0.0, 100.0, 30.0], [0.0, 100.0, 300.0]])  # UAV 2 is 270 m above
    vel = np.zeros((2, 3))
    t, h, v = closest_approach(tracks, ids, pos, vel)
    assert t[0, 0] == pytest.approx(1000.0 / 60.0)
    assert h[0, 0] == pytest.approx(100.0)
    assert v[0, 1] == pytest.approx(270.0)
    first = tr.new_threats(tracks, ids, pos, vel)
    assert [(a.icao, a.vid) for a in first] == [(7, 1)]
    assert first[0].horizontal_m == pytest.approx(100.0)
    assert tr.new_threats(tracks, ids, pos, vel) == []
    far = tracks_of(cfg, np.array([8]), np.array([[-1000.0, 400.0, 30.0]]),
                    np.array([[60.0, 0.0, 0.0]]))
    assert tr.new_threats(far, ids, pos, vel) == []  # passes 300 m away: no threat


def test_segment_clearance_along_and_at_the_ends() -> None:
    p = np.array([[50.0, 10.0], [-30.0, 0.0], [150.0, -40.0]])
    a = np.zeros((3, 2))
    ab = np.tile([100.0, 0.0], (3, 1))
    d, unit, s = segment_clearance(p, a, ab)
    np.testing.assert_allclose(d, [10.0, 30.0, math.hypot(50.0, 40.0)])
    np.testing.assert_allclose(s, [0.5, 0.0, 1.0])
    np.testing.assert_allclose(unit[0], [0.0, 1.0])


# -- the planner ------------------------------------------------------------------------------

def _one(planner: Planner, pos: list[float], goal: list[float], vel: list[float],
         traffic: TrafficTracks | None, dt: float = 0.1) -> np.ndarray:
    f = FleetInput(np.array([1]), np.array([pos]), np.array([vel]), np.array([goal]),
                   np.zeros(1))
    out: np.ndarray = planner.step(f, dt, traffic).v_cmd[0]
    return out


def _crossing(alt: float) -> TrafficTracks:
    # An aircraft 1200 m west of the UAV's path flying east at 60 m/s, 200 m ahead of the UAV.
    return tracks_of(TrafficConfig(), np.array([1]), np.array([[-1200.0, 200.0, alt]]),
                     np.array([[60.0, 0.0, 0.0]]))


def test_traffic_at_our_altitude_stops_the_approach_to_its_predicted_volume() -> None:
    cfg = PlannerConfig()
    free = _one(Planner(cfg), [0, 0, 30], [0, 800, 30], [0, 10, 0], None)
    held = _one(Planner(cfg), [0, 0, 30], [0, 800, 30], [0, 10, 0], _crossing(30.0))
    assert free[1] > 9.0
    # 100 m outside the 300 m protection radius of the track: braking, not cruising on.
    assert held[1] < free[1] - 0.2


def test_traffic_far_above_changes_nothing() -> None:
    cfg = PlannerConfig()
    free = _one(Planner(cfg), [0, 0, 30], [0, 800, 30], [0, 10, 0], None)
    high = _one(Planner(cfg), [0, 0, 30], [0, 800, 30], [0, 10, 0], _crossing(180.0))
    np.testing.assert_array_equal(free, high)


def test_inside_the_predicted_volume_descend_or_hold() -> None:
    inside = tracks_of(TrafficConfig(), np.array([1]), np.array([[-500.0, 100.0, 60.0]]),
                       np.array([[60.0, 0.0, 0.0]]))
    cfg = PlannerConfig(min_altitude_m=10.0)
    v = _one(Planner(cfg), [0, 0, 60], [0, 800, 60], [0, 0, 0], inside)
    assert v[2] < 0.0  # descends
    hold = Planner(cfg, traffic_cfg=TrafficConfig(action="hold"))
    vh = _one(hold, [0, 0, 60], [0, 800, 60], [0, 0, 0], inside)
    assert vh[2] == pytest.approx(0.0) and np.hypot(vh[0], vh[1]) == pytest.approx(0.0)


def _east(x0: float, speed: float) -> TrafficTracks:
    # An aircraft on the x axis flying east (m/s) at the UAV's altitude, heard at x0 (m).
    return tracks_of(TrafficConfig(), np.array([1]), np.array([[x0, 0.0, 30.0]]),
                     np.array([[speed, 0.0, 0.0]]))


def _waits(tr: TrafficTracks, to_t: list[float]) -> tuple[bool, float]:
    # One UAV 400 m south of the track (100 m outside its 300 m volume, in the 200 m band).
    wait, clear = traffic_waits(PlannerConfig(), TrafficConfig(), tr, np.array([[0.0, -400.0]]),
                                np.array([to_t]), np.array([30.0]))
    return bool(wait[0]), float(clear[0])


def test_a_leg_across_a_fast_aircrafts_track_waits_at_the_edge_of_its_volume() -> None:
    # 60 m/s against 10 m/s: the volume grows ahead faster than a detour round it.
    assert _waits(_east(-1200.0, 60.0), [0.0, 1200.0]) == (True, 100.0)
    # A goal on this side of the track, or a still aircraft (a disk: flown round), no wait.
    assert _waits(_east(-1200.0, 60.0), [0.0, -300.0]) == (False, math.inf)
    assert _waits(_east(-1200.0, 0.0), [0.0, 1200.0]) == (False, math.inf)


def test_a_slow_aircraft_is_waited_for_only_when_that_is_sooner_than_the_detour() -> None:
    # 5 m/s: the detour is half the volume's circumference at 10 m/s, pi 300 / 10 = 94 s.
    # Crossing 100 m ahead of it: past in (100 + 300) / 5 = 80 s, wait; 1200 m: 300 s, go round.
    assert _waits(_east(-100.0, 5.0), [0.0, 1200.0])[0]
    assert not _waits(_east(-1200.0, 5.0), [0.0, 1200.0])[0]


@pytest.mark.parametrize(("wait", "stops_beyond_m"), [(True, 385.0), (False, 340.0)])
def test_a_waiting_uav_hovers_outside_the_band_the_classic_push_lets_it_enter(
    wait: bool, stops_beyond_m: float
) -> None:
    planner = Planner(PlannerConfig(traffic_wait=wait, traffic_timed=False))
    pos, vel = np.array([0.0, -400.0, 30.0]), np.array([0.0, 10.0, 0.0])
    for k in range(100):  # 10 s at 10 Hz, the aircraft flown on by 6 m a tick
        vel = _one(planner, list(pos), [0.0, 800.0, 30.0], list(vel), _east(-1200.0 + 6.0 * k, 60.0))
        pos = pos + 0.1 * vel
    assert np.hypot(vel[0], vel[1]) < 1.5 and abs(pos[0]) < 1e-6
    assert -pos[1] > stops_beyond_m
    assert (-pos[1] > 385.0) == wait


def test_timed_miss_is_the_closest_approach_of_the_two_flights() -> None:
    p, a, v = np.array([[0.0, -400.0]]), np.array([[-1200.0, 0.0]]), np.array([[60.0, 0.0]])
    still = timed_miss(p, np.zeros((1, 2)), np.zeros(1), a, v, 90.0)
    # North at 10 m/s against east at 60 m/s: closest at t = 76000 / 3700 s, 197.3 m.
    north = timed_miss(p, np.array([[0.0, 1200.0]]), np.array([10.0]), a, v, 90.0)
    # A leg that ends 100 m short of the track: held there, 300 m when the aircraft is abeam.
    short = timed_miss(p, np.array([[0.0, 100.0]]), np.array([10.0]), a, v, 90.0)
    assert float(still[0]) == pytest.approx(400.0)
    assert float(north[0]) == pytest.approx(197.3, abs=0.05)
    assert float(short[0]) == pytest.approx(300.0)


def _exit(x0: float, pos: list[float], goal: list[float]) -> tuple[bool, np.ndarray]:
    cfg, tc = PlannerConfig(), TrafficConfig()
    p, leg = np.array([pos]), np.array([goal]) - np.array([pos])
    has, e = traffic_exits(cfg, tc, _east(x0, 60.0), p, leg, np.array([30.0]),
                           (leg, np.zeros(1), cfg.max_speed_mps), np.zeros((1, 2)),
                           np.zeros(1, dtype=bool))
    return bool(has[0]), e[0]


def _edge_m() -> float:
    # The corridor's edge: the protection radius plus the exit margin (300 + 40 m by default).
    return TrafficConfig().protect_horizontal_m + PlannerConfig().traffic_exit_margin_m


def test_inside_the_corridor_the_exit_is_the_goals_reflection_in_the_near_edge() -> None:
    # 100 m south of the track, goal 400 m east: via the south edge (E = 340 m out) the path
    # is |(400, 200 - 2E)| = 625 m, through (200, -E), the goal's reflection's line meeting
    # the edge halfway; via the north edge 967 m.
    has, e = _exit(-3000.0, [0.0, -100.0], [400.0, -100.0])
    assert has
    np.testing.assert_allclose(e, [200.0, -_edge_m()], atol=1e-9)
    # The same UAV with the aircraft 600 m out (10 s): no exit in time, the repulsion acts.
    assert not _exit(-600.0, [0.0, -100.0], [400.0, -100.0])[0]


def test_a_leg_across_the_corridor_waits_on_its_own_side() -> None:
    # Both edges give the straight leg's length: the near one is taken, where the leg meets it.
    has, e = _exit(-3000.0, [0.0, -400.0], [0.0, 800.0])
    assert has
    np.testing.assert_allclose(e, [0.0, -_edge_m()], atol=1e-9)


def test_a_leg_clear_of_the_aircraft_itself_is_not_pushed() -> None:
    cfg, tc = PlannerConfig(), TrafficConfig()
    p = np.array([[0.0, -400.0], [0.0, -400.0]])
    legs = np.array([[0.0, -300.0], [0.0, 1200.0]])  # away from the track, across it
    free = timed_clear(cfg, tc, _east(-1200.0, 60.0), p, np.full(2, 30.0), legs, np.zeros((2, 2)))
    assert free.tolist() == [True, False]


def test_a_timed_crossing_holds_at_the_exit_and_goes_on_once_the_aircraft_is_past() -> None:
    planner = Planner(PlannerConfig())
    pos, vel = np.array([0.0, -400.0, 30.0]), np.array([0.0, 10.0, 0.0])
    closest = math.inf
    for k in range(400):  # 40 s; the aircraft is abeam at 20 s
        ac = -1200.0 + 6.0 * k
        vel = _one(planner, list(pos), [0.0, 800.0, 30.0], list(vel), _east(ac, 60.0))
        pos = pos + 0.1 * vel
        closest = min(closest, math.hypot(pos[0] - ac, pos[1]))
    # Held at the edge (the 300 m radius plus the margin), then on its way north again.
    assert _edge_m() - 2.0 < closest < _edge_m() + 2.0
    assert pos[1] > -250.0 and vel[1] > 9.0


def test_altitude_hold_respects_the_altitude_limits() -> None:
    cfg = PlannerConfig(min_altitude_m=15.0, max_altitude_m=50.0)
    up = _one(Planner(cfg), [0, 0, 50], [0, 100, 120], [0, 0, 0], None)
    down = _one(Planner(cfg), [0, 0, 15], [0, 100, 0], [0, 0, 0], None)
    assert up[2] == pytest.approx(0.0) and down[2] == pytest.approx(0.0)


def _pair_step(cfg: PlannerConfig, z1: float, z2: float) -> np.ndarray:
    # Head-on pair 60 m apart, each at cruise towards the other's start.
    f = FleetInput(np.array([1, 2]), np.array([[0.0, 0.0, z1], [60.0, 0.0, z2]]),
                   np.array([[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]]),
                   np.array([[400.0, 0.0, z1], [-340.0, 0.0, z2]]), np.zeros(2))
    out: np.ndarray = Planner(cfg).step(f, 0.1).f_uav
    return out


@settings(max_examples=40, deadline=None)
@given(z1=st.floats(0.0, 200.0), gap=st.floats(0.0, 200.0))
def test_pairs_repel_only_within_the_vertical_bands(z1: float, gap: float) -> None:
    cfg = PlannerConfig()
    f = _pair_step(cfg, z1, z1 + gap)
    repels = bool(np.abs(f).sum() > 0.0)
    band = cfg.vertical_danger_band_m + cfg.vertical_warning_band_m
    if gap >= band:
        assert not repels
    elif gap < band - 1e-6:
        assert repels


@settings(max_examples=20, deadline=None)
@given(z=st.floats(0.0, 200.0))
def test_equal_heights_repel_as_the_planar_planner(z: float) -> None:
    np.testing.assert_array_equal(_pair_step(PlannerConfig(), z, z),
                                  _pair_step(PlannerConfig(), 0.0, 0.0))


def test_report_counts_3d_danger_and_traffic_entries() -> None:
    t = np.arange(3.0)
    pos = np.array([[[0, 0, 20], [5, 0, 20]], [[0, 0, 20], [5, 0, 80]], [[0, 0, 20], [5, 0, 25]]],
                   dtype=np.float64)
    air = np.array([[[1000.0, 0, 20]], [[200.0, 0, 20]], [[0, 0, 150]]])
    tr = Tracks(t, pos, np.array([1, 2]), pos[0], pos[0], air, np.array([9]))
    rep = compute_report(tr, PlannerConfig(), Obstacles.none(), adsb=TrafficConfig())
    # Sample 0 and 2 are inside r_u and the vertical band: two entries; 1 is layered.
    assert rep["system"]["danger_entries_uav"] == 2
    # Sample 1: both UAVs 200 m and 195 m from the aircraft, 0 m and 60 m below it.
    assert rep["system"]["danger_entries_traffic"] == 2
    assert rep["traffic"][0]["min_horizontal_m"] == pytest.approx(195.0)
    level = Tracks(t, pos[:, :, :] * [1, 1, 0], np.array([1, 2]), pos[0], pos[0])
    assert compute_report(level, PlannerConfig(), Obstacles.none())["system"]["danger_entries"] == 1


def test_simulated_report_matches_the_wire() -> None:
    ev = report_of(5, np.array([0.0, 60.0, 1.0]), 30.0, "ABC")
    assert ev.heading_rad == pytest.approx(0.0) and ev.speed_h_mps == pytest.approx(60.0)
    assert ev.climb_mps == pytest.approx(1.0) and ev.flags & 0x0F == 0x0F


def test_traffic_config_keys() -> None:
    cfg = parse_config("""
[adsb]
protect_horizontal_m = 500.0
action = "hold"

[[vehicle]]
system_id = 1
goal = { east_m = 10.0, north_m = 0.0 }

[[traffic]]
icao = 0xABCDEF
callsign = "X1"
start = { east_m = -100.0, north_m = 0.0, up_m = 30.0 }
velocity = { east_mps = 50.0 }

[adsb_sim]
count = 3
seed = 4
""")
    assert cfg.adsb.protect_horizontal_m == 500.0 and cfg.adsb.action == "hold"
    assert cfg.traffic[0].icao == 0xABCDEF and cfg.traffic[0].velocity_enu_mps == (50.0, 0.0, 0.0)
    assert cfg.adsb_sim.count == 3
    with pytest.raises(Exception, match="icao"):
        parse_config("""
[[vehicle]]
system_id = 1
goal = { east_m = 10.0, north_m = 0.0 }
[[traffic]]
icao = 0
start = { east_m = 0.0, north_m = 0.0 }
""")
