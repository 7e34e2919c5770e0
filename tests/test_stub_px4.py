"""Pure tier: the PX4 personality's rules with PX4's literal values (fake clock, no sockets)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import StubConfig
from sitl_stub.vehicle import Personality, px4_custom_mode
from tests.stub_harness import FAST, HOME, Gcs, Harness

M = mavlink
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
MODE = M.MAV_CMD_DO_SET_MODE
TAKEOFF = M.MAV_CMD_NAV_TAKEOFF
NAN = math.nan
# PX4 custom_mode words (main << 16 | sub << 24), as PX4 heartbeats carry them.
HOLD = 0x03040000  # AUTO.LOITER: 50593792
TAKEOFF_WORD = 0x02040000  # AUTO.TAKEOFF: 33816576
OFFBOARD = 393216  # main 6
LAND_WORD = 0x06040000
RTL_WORD = 0x05040000
POSCTL = 196608  # main 3
MANUAL = 65536  # main 1
# Measured on PX4 SITL's onboard link (facts file, "Stream load").
ONBOARD = {
    "ATTITUDE": 100.0, "GLOBAL_POSITION_INT": 50.0, "HIGHRES_IMU": 50.0,
    "ATTITUDE_QUATERNION": 50.0, "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0,
    "TIMESYNC": 10.0, "ALTITUDE": 10.0, "DISTANCE_SENSOR": 10.0, "ATTITUDE_TARGET": 10.0,
    "POSITION_TARGET_LOCAL_NED": 10.0, "SERVO_OUTPUT_RAW": 10.0,
}


def px4(stub: StubConfig = FAST, n: int = 1) -> tuple[Harness, Gcs]:
    h = Harness(n, stub=stub, personality=Personality.PX4)
    return h, h.peer()


def ready(h: Harness, g: Gcs) -> None:
    h.run(FAST.position_estimate_s + 0.1)
    assert g.command(ARM, 1) == M.MAV_RESULT_ACCEPTED


def test_onboard_link_streams_what_px4_streams_at_its_default_rates() -> None:
    h, g = px4()
    h.run(FAST.position_estimate_s + 0.5)
    g.rx_bytes = 0
    rates = g.rates(5.0)
    for name, hz in ONBOARD.items():
        assert rates.get(name, 0.0) == pytest.approx(hz, rel=0.05), name
    total = sum(rates.values())
    assert 380.0 <= total <= 420.0  # ~400 msg/s
    assert 20_000 <= g.rx_bytes / 5.0 <= 28_000  # ~24 kB/s
    # The positions are real, not filler: where the vehicle is.
    h.run(0.1)
    last = g.take("GLOBAL_POSITION_INT")[-1]
    assert last.lat == pytest.approx(HOME.lat_deg * 1e7, abs=2) and last.alt == 584_000


def test_stream_profiles_are_configurable() -> None:
    h, g = px4(StubConfig(position_estimate_s=1.0, px4_stream="minimal", telemetry_rate_hz=10.0))
    h.run(1.5)
    rates = g.rates(4.0)
    assert rates["GLOBAL_POSITION_INT"] == pytest.approx(10.0, rel=0.05)
    assert rates["ATTITUDE"] == pytest.approx(4.0, rel=0.1) and "HIGHRES_IMU" not in rates
    h, g = px4(StubConfig(position_estimate_s=1.0, px4_stream="normal"))
    h.run(1.5)
    rates = g.rates(4.0)
    assert rates["GLOBAL_POSITION_INT"] == pytest.approx(50.0, rel=0.05)  # SITL GCS link
    assert rates["ATTITUDE"] == pytest.approx(50.0, rel=0.05) and "ODOMETRY" not in rates
    assert rates["RC_CHANNELS"] == pytest.approx(20.0, rel=0.05)


def test_set_message_interval_is_per_link_disables_and_restores_defaults() -> None:
    h, a = px4()
    b = h.peer("other")
    h.run(1.5)
    interval = M.MAV_CMD_SET_MESSAGE_INTERVAL
    assert a.command(interval, 33, -1) == M.MAV_RESULT_ACCEPTED  # -1: off
    assert a.command(interval, 30, 200_000) == M.MAV_RESULT_ACCEPTED  # ATTITUDE at 5 Hz
    assert a.command(interval, 105, 1_000_000) == M.MAV_RESULT_ACCEPTED  # HIGHRES_IMU 1 Hz
    b.take()
    ra = a.rates(4.0)
    assert "GLOBAL_POSITION_INT" not in ra
    assert ra["ATTITUDE"] == pytest.approx(5.0, rel=0.1)
    assert ra["HIGHRES_IMU"] == pytest.approx(1.0, rel=0.3)
    gpi_b = len(b.take("GLOBAL_POSITION_INT")) / 4.0
    assert gpi_b == pytest.approx(50.0, rel=0.05)  # the other link keeps PX4's default
    assert a.command(interval, 33, 0) == M.MAV_RESULT_ACCEPTED  # 0: back to the default
    assert a.command(interval, 30, 0) == M.MAV_RESULT_ACCEPTED
    ra = a.rates(2.0)
    assert ra["GLOBAL_POSITION_INT"] == pytest.approx(50.0, rel=0.05)
    assert ra["ATTITUDE"] == pytest.approx(100.0, rel=0.05)
    assert a.command(interval, 9999, 100_000) == M.MAV_RESULT_DENIED  # no such message


def test_takeoff_0_0_20_is_accepted_never_climbs_and_is_disarmed_by_the_land_detector() -> None:
    h, g = px4()
    ready(h, g)
    # ArduPilot's form: params 5-7 = 0, 0, 20. PX4 reads 20 m AMSL at 0 deg, 0 deg.
    assert g.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 20) == M.MAV_RESULT_ACCEPTED
    texts = [t.text for t in g.take("STATUSTEXT")]
    assert "Already higher than takeoff altitude" in texts
    v = h.vehicles[0]
    assert v.mode_name == "TAKEOFF" and v.custom_mode == TAKEOFF_WORD
    h.run(9.5)
    assert v.armed and v.mode_name == "TAKEOFF"
    assert h.world.pos[0, 2] == pytest.approx(0.0, abs=1e-6)  # never left the ground
    assert math.hypot(*h.world.pos[0, :2]) < 1e-6  # and never flew towards (0, 0)
    h.run(0.7)
    assert not v.armed  # ~10 s after the take-off
    assert "Disarmed by land detector" in [t.text for t in g.take("STATUSTEXT")]


def test_takeoff_nan_climbs_to_mis_takeoff_alt_then_holds() -> None:
    h, g = px4()
    ready(h, g)
    assert g.command(TAKEOFF, *([NAN] * 7)) == M.MAV_RESULT_ACCEPTED
    assert "Using default takeoff altitude" in [t.text for t in g.take("STATUSTEXT")]
    assert h.vehicles[0].custom_mode == TAKEOFF_WORD
    h.run(6.0)
    assert h.world.pos[0, 2] == pytest.approx(2.5, abs=0.25)  # MIS_TAKEOFF_ALT 2.5 m
    assert h.vehicles[0].custom_mode == HOLD and h.vehicles[0].armed


def test_takeoff_home_amsl_plus_20_climbs_20_m_over_where_it_is() -> None:
    h, g = px4()
    ready(h, g)
    # 0, 0 as the target lat/lon: the stub never flies there (PX4 never did, measured).
    assert g.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 584.0 + 20.0) == M.MAV_RESULT_ACCEPTED
    h.run(14.0)
    assert h.world.pos[0, 2] == pytest.approx(20.0, abs=0.25)
    assert math.hypot(*h.world.pos[0, :2]) < 0.01
    assert h.vehicles[0].mode_name == "HOLD"
    gpi = g.take("GLOBAL_POSITION_INT")[-1]
    assert gpi.relative_alt == pytest.approx(20_000, abs=250)
    assert gpi.alt == pytest.approx(604_000, abs=250)


def test_mode_words_are_px4s_and_target_component_0_or_1_is_accepted() -> None:
    h, g = px4()
    h.run(FAST.position_estimate_s + 0.1)
    hb = g.take("HEARTBEAT")[-1]
    assert hb.autopilot == 12 and hb.custom_mode == HOLD  # boots in AUTO.LOITER
    for (main, sub), word, name in (((3, 0), POSCTL, "POSCTL"), ((1, 0), MANUAL, "MANUAL"),
                                    ((4, 3), HOLD, "HOLD"), ((4, 5), RTL_WORD, "RTL"),
                                    ((4, 6), LAND_WORD, "LAND")):
        assert px4_custom_mode(main, sub) == word
        assert g.command(MODE, 1, main, sub) == M.MAV_RESULT_ACCEPTED
        assert h.vehicles[0].mode_name == name
        h.run(1.05)
        assert g.take("HEARTBEAT")[-1].custom_mode == word
    # SET_MODE carries the whole word.
    g.send(g.tx.set_mode_encode(1, 1, HOLD))
    assert h.vehicles[0].custom_mode == HOLD
    # Component 0 (broadcast) and 1 are PX4's autopilot; component 2 is somebody else.
    g.take()
    g.send(g.tx.command_long_encode(1, 0, MODE, 0, 1, 3, 0, 0, 0, 0, 0))
    assert g.take("COMMAND_ACK")[-1].result == M.MAV_RESULT_ACCEPTED
    g.send(g.tx.command_long_encode(1, 2, MODE, 0, 1, 1, 0, 0, 0, 0, 0))
    assert not g.take("COMMAND_ACK") and h.vehicles[0].mode_name == "POSCTL"


def test_answers_before_the_estimate_and_disarmed_are_px4s() -> None:
    """As measured on PX4 SIH (tests/probes.py): arming before the estimate is TEMPORARILY_REJECTED
    with no text; disarmed, NAV_TAKEOFF and OFFBOARD (no setpoints) are accepted, and a main
    mode PX4 does not know is accepted and changes nothing."""
    h, g = px4()
    assert g.command(ARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED  # 1, not ArduPilot's 4
    assert not g.take("STATUSTEXT")
    h.run(FAST.position_estimate_s + 0.1)
    v = h.vehicles[0]
    assert g.command(MODE, 1, 9, 0) == M.MAV_RESULT_ACCEPTED  # no main mode 9: unchanged
    assert v.mode_name == "HOLD"
    assert g.command(TAKEOFF, *([NAN] * 7)) == M.MAV_RESULT_ACCEPTED  # disarmed
    assert v.mode_name == "TAKEOFF" and not v.armed
    h.run(2.0)
    assert h.world.pos[0, 2] < 0.1  # nothing climbs
    assert g.command(MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED  # OFFBOARD, disarmed, no stream
    h.run(2.0)  # past COM_OF_LOSS_T: disarmed, no failsafe
    assert v.mode_name == "OFFBOARD"
    assert g.command(MODE, 1, 4, 3) == M.MAV_RESULT_ACCEPTED
    assert g.command(ARM, 1) == M.MAV_RESULT_ACCEPTED  # ~2 s after boot (measured)
    assert g.command(MODE, 1, 6, 0) == M.MAV_RESULT_DENIED  # armed: OFFBOARD needs setpoints
    assert "Offboard denied: no setpoint stream" in [t.text for t in g.take("STATUSTEXT")]


def test_offboard_flies_from_the_ground_in_local_and_body_frames_only() -> None:
    h, g = px4()
    ready(h, g)
    h.run(1.2, every=0.1, action=lambda: g.velocity(0, 0, -1.0))
    assert g.command(MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    v = h.vehicles[0]
    dropped = v.counters.setpoints_dropped
    # LOCAL_OFFSET_NED (7) is ArduPilot's: PX4 multicopters ignore it.
    h.run(0.5, every=0.1, action=lambda: g.velocity(3.0, 0, 0, frame=7))
    assert v.counters.setpoints_dropped >= dropped + 4
    h.run(3.0, every=0.1, action=lambda: g.velocity(2.0, 0, -1.0, frame=8))  # BODY_NED
    assert h.world.pos[0, 2] > 1.5 and h.world.pos[0, 1] > 2.0  # north: heading 0
    assert v.mode_name == "OFFBOARD"


def test_hand_over_to_hold_from_offboard_as_the_stopping_daemon_sends_it() -> None:
    """DO_SET_MODE(1, 4, 3), the daemon's hand-over: accepted in flight, Hold, no failsafe."""
    h, g = px4()
    ready(h, g)
    h.run(1.2, every=0.1, action=lambda: g.velocity(0, 0, -1.0))
    assert g.command(MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    h.run(4.0, every=0.1, action=lambda: g.velocity(4.0, 0, -1.0))
    v = h.vehicles[0]
    assert v.mode_name == "OFFBOARD" and h.world.vel[0, 1] > 3.0  # ENU: north
    g.take()
    # The literal parameters the daemon sends (companion.daemon.DaemonCore.hand_over).
    assert g.command(MODE, 1.0, 4.0, 3.0) == M.MAV_RESULT_ACCEPTED
    assert v.mode_name == "HOLD" and v.custom_mode == HOLD and v.armed
    h.run(5.0)  # no setpoints any more: well past COM_OF_LOSS_T (1 s)
    assert v.mode_name == "HOLD" and v.armed
    assert abs(h.world.vel[0, 0]) < 0.2 and abs(h.world.vel[0, 1]) < 0.2  # stopped, holding
    assert "Failsafe: offboard signal lost, returning" not in [t.text for t in g.take("STATUSTEXT")]
    assert g.take("HEARTBEAT")[-1].custom_mode == HOLD


def test_without_the_hand_over_silence_in_offboard_is_the_failsafe() -> None:
    h, g = px4()
    ready(h, g)
    h.run(1.2, every=0.1, action=lambda: g.velocity(0, 0, -1.0))
    assert g.command(MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
    g.take()
    h.run(0.8)
    assert h.vehicles[0].mode_name == "OFFBOARD"  # inside COM_OF_LOSS_T = 1 s
    h.run(0.5)
    assert h.vehicles[0].mode_name == "RTL"  # COM_OBL_RC_ACT's default without RC (measured)
    assert "Failsafe: offboard signal lost, returning" in [t.text for t in g.take("STATUSTEXT")]


def test_signed_links_carry_the_full_stream_signed() -> None:
    key = bytes(range(32))
    h = Harness(personality=Personality.PX4, signing_key=key)
    good = h.peer("good", key_bytes=key)
    bad = h.peer("bad", key_bytes=bytes(32))
    h.run(FAST.position_estimate_s + 0.5)
    rates = good.rates(2.0)
    assert rates["GLOBAL_POSITION_INT"] == pytest.approx(50.0, rel=0.05)
    assert rates["HIGHRES_IMU"] == pytest.approx(50.0, rel=0.05)  # fillers are signed too
    assert set(bad.rates(1.0)) == {"BAD_DATA"}  # a parser with another key accepts nothing
