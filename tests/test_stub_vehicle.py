"""Pure tier: the sans-IO stub vehicle fed literal pymavlink bytes on a fake clock."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import FaultConfig, StubConfig
from sitl_stub.truth import TruthWriter, format_records, read_truth_log
from sitl_stub.vehicle import (
    Personality,
    load_signing_key,
    px4_custom_mode,
)
from tests.stub_harness import FAST, Gcs, Harness, fly_to_hover

M = mavlink
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
MODE = M.MAV_CMD_DO_SET_MODE
TAKEOFF = M.MAV_CMD_NAV_TAKEOFF


def heartbeat(h: Harness, key: str = "gcs") -> Any:
    h.run(1.05)
    return h.gcs[key].take("HEARTBEAT")[-1]


@pytest.mark.parametrize("byte_by_byte", [False, True])
def test_readiness_is_staged_and_refusals_are_explicit(byte_by_byte: bool) -> None:
    h = Harness()
    g = h.peer()
    g.byte_by_byte = byte_by_byte
    assert g.command(MODE, 1, 4) == M.MAV_RESULT_ACCEPTED  # GUIDED at boot
    assert g.command(ARM, 1) == M.MAV_RESULT_FAILED  # 4: no position estimate yet
    texts = [t.text for t in g.take("STATUSTEXT")]
    assert "Arm: Need Position Estimate" in texts
    h.run(FAST.position_estimate_s + 0.05)
    assert g.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_FAILED  # not yet
    # Armed, never took off: disarms itself after disarm_without_takeoff_s.
    h.run(FAST.disarm_without_takeoff_s - 0.2)
    assert h.vehicles[0].armed
    h.run(0.4)
    assert not h.vehicles[0].armed
    assert not heartbeat(h).base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert g.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_ACCEPTED
    hb = heartbeat(h)
    assert hb.custom_mode == 4 and hb.base_mode & 129 == 129


def test_takeoff_climbs_to_altitude_above_home_and_hovers() -> None:
    h = Harness()
    g = h.peer()
    fly_to_hover(h, g, alt=6.0)
    z = h.world.pos[0, 2]
    assert abs(z - 6.0) < 0.1
    h.run(3.0)
    assert abs(h.world.pos[0, 2] - 6.0) < 0.05
    assert h.speed() < 0.01
    ess = g.take("EXTENDED_SYS_STATE")[-1]
    assert ess.landed_state == M.MAV_LANDED_STATE_IN_AIR


def test_velocity_tracking_timeout_and_braking_match_arducopter() -> None:
    h = Harness()
    g = h.peer()
    fly_to_hover(h, g, alt=5.0)
    t0 = h.t
    reached = None
    z0 = h.world.pos[0, 2]

    def send() -> None:
        g.velocity(0.0, 5.0)  # 5 m/s east (NED: vy)

    end = t0 + 6.0
    while h.t < end - 1e-9:
        h.run(0.1, action=send, every=0.1)
        if reached is None and h.speed() >= 4.5:
            reached = h.t - t0
    assert reached is not None and 2.0 <= reached <= 2.9  # measured ~2.4 s
    v = h.world.vel[0]
    assert abs(v[0] - 5.0) < 0.05 and abs(v[1]) < 0.01  # east, within a few cm/s
    assert abs(h.world.pos[0, 2] - z0) < 0.05
    last = h.t - 0.1
    h.run(2.8)  # the target is held for GUID_TIMEOUT (3 s) after the last setpoint
    assert h.speed() > 4.9
    stopped = None
    while h.t - last < 8.0:
        h.run(DT_STEP)
        if h.speed() < 0.2:
            stopped = h.t - last
            break
    assert stopped is not None and 5.0 <= stopped <= 6.2  # measured ~5.6 s


DT_STEP = 0.02


def test_setpoints_ignored_in_loiter_when_disarmed_and_for_other_systems() -> None:
    h = Harness(n=2)
    g = h.peer()
    fly_to_hover(h, g, alt=4.0)
    before = h.world.pos[0].copy()
    # For another system id: vehicle 1 must ignore it even though the bytes reach it.
    h.run(1.0, every=0.1, action=lambda: g.velocity(5.0, 0.0, target=2, vehicle=0))
    assert np.allclose(h.world.pos[0, :2], before[:2], atol=1e-6)
    assert h.vehicles[0].counters.skipped > 0
    # In LOITER setpoints move nothing.
    assert g.command(MODE, 1, 5) == M.MAV_RESULT_ACCEPTED
    h.run(2.0, every=0.1, action=lambda: g.velocity(5.0, 0.0))
    assert np.allclose(h.world.pos[0, :2], before[:2], atol=1e-3)
    assert h.vehicles[0].counters.setpoints_dropped >= 10
    # Vehicle 2 (on the ground, disarmed) ignored everything too.
    assert np.allclose(h.world.pos[1], [5.0, 0.0, 0.0])
    # Back in GUIDED the same setpoint moves vehicle 1 north.
    assert g.command(MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    h.run(2.0, every=0.1, action=lambda: g.velocity(5.0, 0.0))
    assert h.world.pos[0, 1] - before[1] > 2.0


def test_position_and_body_frames() -> None:
    h = Harness()
    g = h.peer()
    fly_to_hover(h, g, alt=5.0)
    v = h.vehicles[0]
    assert v.ekf_origin_enu is not None
    # Position only (3576) in LOCAL_NED: relative to the EKF origin, z down.
    h.run(12.0, every=0.1, action=lambda: g.send(g.tx.set_position_target_local_ned_encode(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3576, 10.0, -4.0, -8.0, 0, 0, 0, 0, 0, 0, 0, 0)))
    assert np.allclose(h.world.pos[0] - v.ekf_origin_enu, [-4.0, 10.0, 8.0], atol=0.3)
    # Velocity + yaw (2503): face east, then BODY_NED forward is east.
    h.run(3.0, every=0.1, action=lambda: g.velocity(0, 0, mask=2503, yaw=math.pi / 2))
    assert abs(v.yaw - math.pi / 2) < 0.02
    h.run(4.0, every=0.1, action=lambda: g.velocity(3.0, 0.0, frame=M.MAV_FRAME_BODY_NED,
                                                      mask=3527))
    vel = h.world.vel[0]
    assert vel[0] > 2.5 and abs(vel[1]) < 0.1
    hdg = g.take("GLOBAL_POSITION_INT")[-1].hdg
    assert abs(hdg - 9000) < 200


def test_global_position_int_units() -> None:
    h = Harness()
    g = h.peer()
    h.run(0.5)
    early = g.take("GLOBAL_POSITION_INT")
    assert len(early) >= 4 and all(m.lat == 0 and m.lon == 0 for m in early)
    fly_to_hover(h, g, alt=5.0)
    h.run(3.0, every=0.1, action=lambda: g.velocity(2.0, -1.0, -0.5))  # N, W, up
    h.run(0.3, every=0.1, action=lambda: g.velocity(2.0, -1.0, -0.5))
    m = g.take("GLOBAL_POSITION_INT")[-1]
    lat, lon, alt = h.world.geodetic()
    assert abs(m.lat - lat[0] * 1e7) <= 20 and abs(m.lon - lon[0] * 1e7) <= 20
    assert abs(m.alt - alt[0] * 1000) <= 50
    assert abs(m.relative_alt - h.world.pos[0, 2] * 1000) <= 50  # home is on the ground at 0
    v = h.world.vel[0]
    assert abs(m.vx - v[1] * 100) <= 10 and abs(m.vy - v[0] * 100) <= 10  # NED cm/s
    assert abs(m.vz + v[2] * 100) <= 10 and m.vz < 0  # climbing: negative down
    # Sent at the last 10 Hz slot: at most 100 ms before now.
    assert 0 <= (h.t - h.vehicles[0].boot_s) * 1000 - m.time_boot_ms <= 105


def test_message_interval_is_per_peer_and_request_message_answers() -> None:
    h = Harness()
    a = h.peer("a")
    b = h.peer("b")
    assert a.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 500_000) == M.MAV_RESULT_ACCEPTED
    assert a.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == M.MAV_RESULT_ACCEPTED
    a.take()
    b.take()
    h.run(4.0)
    assert 7 <= len(a.take("GLOBAL_POSITION_INT")) <= 9
    assert 39 <= len(b.take("GLOBAL_POSITION_INT")) <= 41
    assert not a.take("ATTITUDE") and b.take("ATTITUDE")
    assert a.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 0) == M.MAV_RESULT_ACCEPTED  # default
    a.take()
    h.run(2.0)
    assert 19 <= len(a.take("GLOBAL_POSITION_INT")) <= 21
    assert a.command(M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
    av = a.take("AUTOPILOT_VERSION")
    assert av and av[0].capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert a.command(M.MAV_CMD_REQUEST_MESSAGE, 242) == M.MAV_RESULT_ACCEPTED
    assert a.take("HOME_POSITION")
    assert a.command(12345) == M.MAV_RESULT_UNSUPPORTED
    a.send(a.tx.param_request_list_encode(1, 1))
    pv = a.take("PARAM_VALUE")
    assert pv and pv[0].param_count == len(pv)
    a.send(a.tx.mission_request_list_encode(1, 1, 0))
    assert a.take("MISSION_COUNT")[0].count == 0


def test_signing_rejects_unsigned_and_signs_everything() -> None:
    key = bytes(range(32))
    h = Harness(signing_key=key)
    good = h.peer("good", key_bytes=key)
    bad = h.peer("bad", key_bytes=bytes(32))
    plain = h.peer("plain")
    h.run(FAST.position_estimate_s + 0.1)
    v = h.vehicles[0]
    assert plain.command(MODE, 1, 4) is None
    assert bad.command(MODE, 1, 4) is None
    assert v.mode_name == "STABILIZE"
    assert v.counters.unsigned_rejected == 1 and v.counters.bad_signature == 1
    assert good.command(MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    assert v.mode_name == "GUIDED"
    # What it sends is signed with the key: a parser with the key accepts it ...
    assert good.take("HEARTBEAT")
    # ... and a parser with the wrong key rejects it.
    assert not bad.take("HEARTBEAT")
    assert load_signing_key(key.hex().encode() + b"\n") == key
    with pytest.raises(ValueError):
        load_signing_key(b"short")


def test_px4_offboard_needs_a_stream_and_fails_safe_to_return() -> None:
    h = Harness(personality=Personality.PX4)
    g = h.peer()
    h.run(FAST.position_estimate_s + 0.1)
    hb = heartbeat(h)
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == px4_custom_mode(4, 3)  # AUTO.LOITER
    assert g.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    # Offboard without a setpoint stream, armed: denied.
    assert g.command(MODE, 1, 6, 0) == M.MAV_RESULT_DENIED
    h.run(0.5, every=0.1, action=lambda: g.velocity(0, 0, -1.0))
    assert g.command(MODE, 1, 6, 0) == M.MAV_RESULT_DENIED  # streamed only 0.5 s
    h.run(0.7, every=0.1, action=lambda: g.velocity(0, 0, -1.0))
    assert g.command(MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    h.run(3.0, every=0.1, action=lambda: g.velocity(1.0, 0, -1.0))
    assert h.vehicles[0].mode_name == "OFFBOARD"
    assert h.world.pos[0, 2] > 1.5 and h.world.pos[0, 1] > 1.0
    h.run(0.9)
    assert h.vehicles[0].mode_name == "OFFBOARD"
    h.run(0.3)  # > COM_OF_LOSS_T (1 s) without setpoints: Return, as measured on SIH
    assert h.vehicles[0].mode_name == "RTL"
    assert heartbeat(h).custom_mode == px4_custom_mode(4, 5)


def test_px4_takeoff_goes_auto_takeoff_then_loiter() -> None:
    h = Harness(personality=Personality.PX4)
    g = h.peer()
    h.run(FAST.position_estimate_s + 0.1)
    assert g.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(TAKEOFF, *([math.nan] * 7)) == M.MAV_RESULT_ACCEPTED  # MIS_TAKEOFF_ALT
    assert h.vehicles[0].mode_name == "TAKEOFF"
    h.run(5.0)
    assert h.vehicles[0].mode_name == "HOLD"
    assert abs(h.world.pos[0, 2] - 2.5) < 0.25


def test_land_disarms_and_rtl_returns_home() -> None:
    h = Harness()
    g = h.peer()
    fly_to_hover(h, g, alt=4.0)
    h.run(4.0, every=0.1, action=lambda: g.velocity(4.0, 3.0))
    assert np.hypot(*h.world.pos[0, :2]) > 8.0
    assert g.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    h.run(30.0)
    assert h.vehicles[0].mode_name == "RTL"
    assert np.hypot(*h.world.pos[0, :2]) < 1.0
    h.run(30.0)  # RTL_LOIT_TIME, then land from 15 m
    assert not h.vehicles[0].armed
    assert h.world.pos[0, 2] == pytest.approx(0.0, abs=1e-6)
    # LAND directly.
    h2 = Harness()
    g2 = h2.peer()
    fly_to_hover(h2, g2, alt=2.0)
    assert g2.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    h2.run(5.0)
    assert not h2.vehicles[0].armed and h2.vehicles[0].mode_name == "LAND"


def test_faults_are_seeded_and_replay() -> None:
    def run(seed: int) -> list[int]:
        f = FaultConfig(loss_out_pct=50.0, seed=seed)
        h = Harness(faults=f)
        g = h.peer()
        h.run(4.0)
        return [m.time_boot_ms for m in g.take("GLOBAL_POSITION_INT")]

    a, b, c = run(1), run(1), run(2)
    assert a == b and a != c
    assert 10 <= len(a) <= 30  # about half of 40


def test_latency_duplicates_and_link_cut() -> None:
    f = FaultConfig(latency_ms=200.0, duplicate_pct=100.0, link_cut_at_s=2.0, link_cut_for_s=1.0)
    h = Harness(faults=f)
    g = h.peer()
    g.send(g.tx.command_long_encode(1, 1, MODE, 0, 1, 4, 0, 0, 0, 0, 0))
    assert not g.take("COMMAND_ACK")  # the command is still in flight
    h.run(0.25)
    assert h.vehicles[0].mode_name == "GUIDED"
    h.run(0.25)
    assert len(g.take("COMMAND_ACK")) >= 2  # duplicated (both ways)
    h.run(1.85)  # 2.35 s since start: the cut began at 2.0, the last 200 ms delivered
    g.take()
    h.run(0.6)
    assert not g.take("GLOBAL_POSITION_INT")  # cut
    h.run(1.0)
    assert g.take("GLOBAL_POSITION_INT")


def test_reboot_comes_back_fresh() -> None:
    h = Harness(faults=FaultConfig(reboot_at_s=3.5))
    g = h.peer()
    assert g.command(MODE, 1, 4) == 0
    h.run(1.1)
    assert g.command(ARM, 1) == 0
    h.run(2.5)  # reboot at 3.5 s since start
    v = h.vehicles[0]
    assert v.reboots == 1 and not v.armed and v.mode_name == "STABILIZE"
    g.take()
    h.run(0.9)
    assert not g.take()  # down
    h.run(0.3)
    gpi = g.take("GLOBAL_POSITION_INT")
    assert gpi and gpi[0].time_boot_ms < 300 and gpi[0].lat == 0  # estimate re-runs


def test_gps_noise_changes_reports_not_truth() -> None:
    h = Harness(faults=FaultConfig(gps_noise_m=3.0, seed=5))
    g = h.peer()
    h.run(3.0)
    lat, _lon, _ = h.world.geodetic()
    msgs = [m for m in g.take("GLOBAL_POSITION_INT") if m.lat != 0]
    north = np.array([(m.lat - lat[0] * 1e7) * 1e-7 * math.pi / 180 * 6378137 for m in msgs])
    assert 1.5 < north.std() < 5.0
    assert np.allclose(h.world.pos[0], [0, 0, 0])


def test_truth_log_round_trip(tmp_path: object) -> None:
    from pathlib import Path

    p = Path(str(tmp_path)) / "t.jsonl"
    w = TruthWriter(p)
    enu = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    for k in range(3):
        w.write(format_records(0.02 * k, [1, 2], [1, 2], enu + k, np.zeros(2), np.ones(2),
                               np.full(2, 584.0), enu * 0, ["GUIDED", "LOITER"], [True, False]))
    w.close()
    with p.open("a") as f:
        f.write('{"t": 0.06, "id": 1, "sysid": 1, "en')  # torn last line
    tracks = read_truth_log(p)
    assert set(tracks) == {1, 2}
    t1 = tracks[1]
    assert t1.enu.shape == (3, 3) and np.allclose(t1.enu[2], [3.0, 4.0, 5.0])
    assert t1.mode == ("GUIDED",) * 3 and t1.armed.all() and not tracks[2].armed.any()
    assert np.allclose(t1.at(0.01), [1.5, 2.5, 3.5])


def test_truth_log_keeps_one_sysid_on_two_links_apart_and_reads_old_logs(tmp_path: object) -> None:
    from pathlib import Path

    p = Path(str(tmp_path)) / "t.jsonl"
    enu = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    p.write_text(format_records(0.0, [1, 257], [1, 1], enu, np.zeros(2), np.ones(2),
                                np.full(2, 584.0), enu * 0, ["GUIDED"] * 2, [True, True]))
    tracks = read_truth_log(p)
    assert set(tracks) == {1, 257}  # vehicle ids: 256 * link index + system id
    assert tracks[1].sysid == tracks[257].sysid == 1 and tracks[257].vehicle_id == 257
    assert np.allclose(tracks[257].enu[0], [0.0, 2.0, 0.0])
    old = Path(str(tmp_path)) / "old.jsonl"  # written before records carried "id"
    old.write_text('{"t": 0.0, "sysid": 3, "enu": [1.0, 2.0, 3.0], "lat": 0.0, "lon": 0.0, '
                   '"alt": 584.0, "vel": [0.0, 0.0, 0.0], "mode": "GUIDED", "armed": true}\n')
    tracks = read_truth_log(old)
    assert set(tracks) == {3} and tracks[3].vehicle_id == tracks[3].sysid == 3
    assert np.allclose(tracks[3].enu[0], [1.0, 2.0, 3.0])


def test_stub_config_timings_are_honoured() -> None:
    h = Harness(stub=StubConfig(position_estimate_s=0.3, takeoff_ready_s=0.6,
                                guided_timeout_s=1.0))
    g = h.peer()
    assert g.command(MODE, 1, 4) == 0
    h.run(0.7)
    assert g.command(ARM, 1) == 0
    assert g.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == 0
    h.run(3.0)
    h.run(3.0, every=0.1, action=lambda: g.velocity(3.0, 0.0))
    h.run(1.0 + 2.2)
    assert h.speed() < 0.2


def test_a_forged_far_future_frame_does_not_lock_out_the_signed_peer() -> None:
    key = bytes(range(32))
    h = Harness(signing_key=key)
    good = h.peer("good", key_bytes=key)
    h.run(FAST.position_estimate_s + 0.1)
    # Same peer, link id, system and component as the genuine sender, a wrong key and a
    # timestamp near the end of time: pymavlink alone would take the timestamp first and
    # refuse every genuine frame after it as a replay.
    forger = Gcs(h, "good", key_bytes=bytes(32))
    forger.tx.signing.timestamp = 2**48 - 2
    forger.send(forger.tx.command_long_encode(1, 1, MODE, 0, 1, 5, 0, 0, 0, 0, 0))
    v = h.vehicles[0]
    assert v.counters.bad_signature == 1 and v.mode_name == "STABILIZE"
    assert good.command(MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    assert v.mode_name == "GUIDED"
