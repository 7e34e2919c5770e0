"""Pure tier: the ArduCopter personality's rules with ArduPilot's literal values (no sockets)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import StubConfig
from tests.stub_harness import FAST, HOME, Gcs, Harness, fly_to_hover

M = mavlink
MODE = M.MAV_CMD_DO_SET_MODE
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF = M.MAV_CMD_NAV_TAKEOFF
# The personality's own default streams (SRn_* defaults), FAST readiness timings.
SRN = StubConfig(position_estimate_s=1.0, takeoff_ready_s=2.0)
GEOFENCE = 1 << 20  # MAV_SYS_STATUS_GEOFENCE
FTP_OPEN_FILE_RO, FTP_RESET_SESSIONS, FTP_ACK, FTP_NAK = 4, 2, 128, 129


def copter(stub: StubConfig = SRN) -> tuple[Harness, Gcs]:
    h = Harness(stub=stub)
    return h, h.peer()


def request_stream(g: Gcs, stream: int, hz: int, start: int = 1) -> None:
    g.send(g.tx.request_data_stream_encode(1, 1, stream, hz, start))


def test_srn_defaults_stream_heartbeat_only_until_asked() -> None:
    _h, g = copter()
    rates = g.rates(3.0)
    assert set(rates) == {"HEARTBEAT"} and rates["HEARTBEAT"] == pytest.approx(1.0, abs=0.34)


def test_request_data_stream_sets_group_rates_on_that_link_and_sends_no_answer() -> None:
    h, a = copter()
    b = h.peer("other")
    h.run(1.5)
    request_stream(a, M.MAV_DATA_STREAM_POSITION, 10)
    assert not a.take("COMMAND_ACK")  # ArduPilot answers REQUEST_DATA_STREAM with data only
    b.take()
    ra = a.rates(2.0)
    assert ra["GLOBAL_POSITION_INT"] == pytest.approx(10.0, rel=0.05)
    assert ra["LOCAL_POSITION_NED"] == pytest.approx(10.0, rel=0.05)
    assert "ATTITUDE" not in ra
    assert {m.get_type() for m in b.take()} == {"HEARTBEAT"}  # per link, as SRn_ is
    # ALL at 4 Hz (what MAVProxy asks for): every group, e.g. EXTRA1, EXTRA2, EXT_STAT.
    request_stream(a, M.MAV_DATA_STREAM_ALL, 4)
    ra = a.rates(3.0)
    for name in ("ATTITUDE", "VFR_HUD", "SYS_STATUS", "GPS_RAW_INT", "RAW_IMU", "AHRS2",
                 "GLOBAL_POSITION_INT", "RC_CHANNELS", "EKF_STATUS_REPORT"):
        assert ra[name] == pytest.approx(4.0, rel=0.15), name
    request_stream(a, M.MAV_DATA_STREAM_EXTRA1, 0, start=0)  # stop one group
    ra = a.rates(2.0)
    assert "ATTITUDE" not in ra and ra["VFR_HUD"] == pytest.approx(4.0, rel=0.15)
    # SET_MESSAGE_INTERVAL still sets single messages, also ones in no group.
    assert a.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 500_000) == M.MAV_RESULT_ACCEPTED
    assert a.rates(2.0)["EXTENDED_SYS_STATE"] == pytest.approx(2.0, rel=0.2)


def test_sys_status_geofence_bit_is_present_and_healthy_enabled_by_fence_enable() -> None:
    h, g = copter(StubConfig(position_estimate_s=1.0, ardupilot_stream="minimal"))
    h.run(1.5)
    s = g.take("SYS_STATUS")[-1]
    assert s.onboard_control_sensors_present & GEOFENCE
    assert s.onboard_control_sensors_health & GEOFENCE  # not breached: MAVProxy stays quiet
    assert not s.onboard_control_sensors_enabled & GEOFENCE  # FENCE_ENABLE 0
    g.send(g.tx.param_set_encode(1, 1, b"FENCE_ENABLE", 1.0, M.MAV_PARAM_TYPE_REAL32))
    assert g.take("PARAM_VALUE")[-1].param_value == 1.0
    h.run(1.05)
    assert g.take("SYS_STATUS")[-1].onboard_control_sensors_enabled & GEOFENCE


def ftp(g: Gcs, seq: int, opcode: int, data: bytes = b"") -> bytes:
    body = seq.to_bytes(2, "little") + bytes((0, opcode, len(data), 0, 0, 0)) + bytes(4) + data
    g.take()
    g.send(g.tx.file_transfer_protocol_encode(0, 1, 1, body.ljust(251, b"\0")))
    replies = g.take("FILE_TRANSFER_PROTOCOL")
    assert len(replies) == 1
    assert replies[0].target_system == 255 and replies[0].target_component == 190
    return bytes(replies[0].payload)


def test_mavftp_naks_the_param_file_at_once_and_acks_session_resets() -> None:
    _h, g = copter()
    r = ftp(g, 7, FTP_OPEN_FILE_RO, b"@PARAM/param.pck?withdefaults=1")
    assert int.from_bytes(r[0:2], "little") == 8  # seq + 1
    assert r[3] == FTP_NAK and r[5] == FTP_OPEN_FILE_RO
    assert r[4] == 2 and r[12:14] == bytes((2, 2))  # FailErrno, ENOENT
    r = ftp(g, 8, FTP_RESET_SESSIONS)
    assert r[3] == FTP_ACK and r[5] == FTP_RESET_SESSIONS


def test_mode_numbers_and_refusals_are_arducopters() -> None:
    h, g = copter()
    assert g.command(ARM, 1) == M.MAV_RESULT_FAILED  # 4 before the position estimate
    assert "Arm: Need Position Estimate" in [t.text for t in g.take("STATUSTEXT")]
    h.run(1.05)
    hb = g.take("HEARTBEAT")[-1]
    assert hb.autopilot == 3 and hb.custom_mode == 0  # ARDUPILOTMEGA, STABILIZE
    for number, name in ((4, "GUIDED"), (5, "LOITER"), (17, "BRAKE"), (6, "RTL"),
                         (9, "LAND"), (0, "STABILIZE")):
        assert g.command(MODE, 1, number) == M.MAV_RESULT_ACCEPTED
        assert h.vehicles[0].mode_name == name
    assert g.command(MODE, 1, 3) == M.MAV_RESULT_FAILED  # AUTO: not simulated, refused
    assert g.command(M.MAV_CMD_DO_SET_ROI_LOCATION) == M.MAV_RESULT_UNSUPPORTED


def test_takeoff_param7_is_metres_above_home_and_params_5_6_are_ignored() -> None:
    h, g = copter()
    assert g.command(MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    h.run(SRN.takeoff_ready_s + 0.1)
    assert g.command(ARM, 1) == M.MAV_RESULT_ACCEPTED
    # PX4's form (lat/lon in 5-6, AMSL in 7) would mean 604 m above home here: ArduCopter
    # reads 7 as relative, so only a relative value is sane.
    assert g.command(TAKEOFF, 0, 0, 0, 0, HOME.lat_deg + 0.01, HOME.lon_deg, 6.0) == 0
    h.run(8.0)
    assert h.world.pos[0, 2] == pytest.approx(6.0, abs=0.1)
    assert math.hypot(*h.world.pos[0, :2]) < 0.01


def test_guided_accepts_change_speed_condition_yaw_and_reposition() -> None:
    h, g = copter()
    fly_to_hover(h, g, alt=5.0)
    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, -1.0) == M.MAV_RESULT_FAILED
    assert g.command(M.MAV_CMD_CONDITION_YAW, 90.0, 30.0, 1, 0) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_CONDITION_YAW, 400.0, 30.0, 1, 0) == M.MAV_RESULT_FAILED
    h.run(2.0)
    assert math.degrees(h.vehicles[0].yaw) == pytest.approx(90.0, abs=0.5)
    # 30 m north at 8 m above home, frame GLOBAL_RELATIVE_ALT_INT (6), as MAVProxy sends it.
    lat = round((HOME.lat_deg + 30.0 / 111_320.0) * 1e7)
    lon = round(HOME.lon_deg * 1e7)
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert g.command_int(M.MAV_CMD_DO_REPOSITION, rel, -1, 0, x=lat, y=lon, z=8.0) == 0
    h.run(4.0)
    assert max(h.speed(), 0.0) <= 3.05  # DO_CHANGE_SPEED's 3 m/s
    h.run(15.0)
    assert h.world.pos[0, 1] == pytest.approx(30.0, abs=0.3)
    assert h.world.pos[0, 2] == pytest.approx(8.0, abs=0.2)
    assert g.command_int(M.MAV_CMD_DO_REPOSITION, rel, -1, 0, x=0, y=0, z=8.0) == 2  # 0, 0
    # Outside GUIDED: denied, unless the CHANGE_MODE flag asks for GUIDED.
    assert g.command(MODE, 1, 5) == M.MAV_RESULT_ACCEPTED
    assert g.command_int(M.MAV_CMD_DO_REPOSITION, rel, -1, 0, x=lat, y=lon, z=9.0) == 2
    flag = M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    assert g.command_int(M.MAV_CMD_DO_REPOSITION, rel, -1, flag, x=lat, y=lon, z=9.0) == 0
    assert h.vehicles[0].mode_name == "GUIDED"


def test_guid_timeout_and_guided_only_setpoints_keep_their_literal_values() -> None:
    h, g = copter(StubConfig(position_estimate_s=1.0, takeoff_ready_s=2.0,
                             ardupilot_stream="minimal"))
    assert h.vehicles[0].params["GUID_TIMEOUT"] == 3.0 and FAST.guided_timeout_s == 3.0
    assert h.vehicles[0].params["RTL_ALT"] == 1500.0  # cm
    fly_to_hover(h, g, alt=4.0)
    h.run(1.0, every=0.1, action=lambda: g.velocity(3.0, 0.0))
    h.run(2.9)
    assert h.speed() > 2.8  # held for GUID_TIMEOUT = 3 s ...
    h.run(3.0)
    assert h.speed() < 0.2  # ... then zeroed and braked


def _aircraft(icao: int) -> tuple[int | bytes, ...]:
    """ADSB_VEHICLE fields (adsb_vehicle_encode's order) of one aircraft."""
    return (icao, -353632610, 1491652300, 1, 634_000, 9000, 3000, 0, b"SIM", 1, 0, 0x4F, 1200)


def test_adsb_vehicle_only_on_the_link_that_asked_one_aircraft_a_message() -> None:
    """As measured on ArduCopter SITL (tests/probes.py) and AP_ADSB::send_adsb_vehicle:
    nothing until a link asks for 246; then one aircraft per message, each list pass at
    most once a second (asked 10 Hz with 3 aircraft: 3 a second; asked 1 Hz: 1 a second)."""
    h, a = copter()
    b = h.peer("other")
    v = h.vehicles[0]
    v.forward_traffic([_aircraft(0xC00000 + k) for k in range(3)], h.t)
    h.run(3.0)
    assert not a.take("ADSB_VEHICLE") and not b.take("ADSB_VEHICLE")  # MAVn_ADSB = 0
    assert a.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 246, 100_000) == M.MAV_RESULT_ACCEPTED
    a.take()
    h.run(4.0)
    got = a.take("ADSB_VEHICLE")
    assert not b.take("ADSB_VEHICLE")  # per channel
    # 3 aircraft, a pass a second for 4 s, plus one: the first pass has no start time, so the
    # second follows it at once (send_start_ms begins at 0 in ArduPilot too).
    assert len(got) == 15
    assert [m.ICAO_address - 0xC00000 for m in got[:6]] == [0, 1, 2, 0, 1, 2]
    assert a.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 246, 1_000_000) == M.MAV_RESULT_ACCEPTED
    a.take()
    h.run(6.0)
    # One a second (each aircraft every 3 s); a due time that finds the pass done within its
    # second sends nothing.
    assert 5 <= len(a.take("ADSB_VEHICLE")) <= 7
    assert a.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 246, -1) == M.MAV_RESULT_ACCEPTED
    a.take()
    h.run(2.0)
    assert not a.take("ADSB_VEHICLE")
