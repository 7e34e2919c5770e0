"""The ArduCopter personality (4.7): modes, readiness, streams by group, commands, MAVFTP.

Sources: ArduPilot's GCS_MAVLink_Parameters.cpp (SRn_* defaults and the messages of each
stream group), GCS_Common.cpp (REQUEST_DATA_STREAM, COMMAND_LONG -> COMMAND_INT for
location commands), ArduCopter GCS_MAVLink_Copter.cpp (DO_REPOSITION, DO_CHANGE_SPEED,
CONDITION_YAW), AC_Fence (the SYS_STATUS geofence bits), and the facts file's measurements.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import StubConfig
from sitl_stub import wire
from sitl_stub.autopilot import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_FAILED,
    Autopilot,
    Command,
    FlightMode,
    Peer,
    Personality,
    Readiness,
    VehicleState,
)
from sitl_stub.flight import LANDED_HEIGHT_M, WPNAV_SPEED_MPS, Guidance, wrap

M = mavlink

MODES: dict[int, FlightMode] = {
    0: FlightMode.STABILIZE, 4: FlightMode.GUIDED, 5: FlightMode.LOITER, 6: FlightMode.RTL,
    9: FlightMode.LAND, 17: FlightMode.BRAKE,
}
NUMBERS = {m: n for n, m in MODES.items()}
RTL_ALT_CM = 1500.0  # RTL_ALT
LAND_SPEED_CMS = 50.0  # LAND_SPEED
HEARTBEAT_INTERVAL_S = 1.0  # sent on every link whatever the stream rates
VERSION_WORD = (4 << 24) | (7 << 16) | (0 << 8) | 255  # 4.7.0 official

# Stream groups (MAV_DATA_STREAM id -> the messages ArduCopter sends in it), and their SRn_*
# defaults: AP_MAV_DEFAULT_STREAM_RATE_* are all 0 Hz for Copter, so a fresh link carries
# HEARTBEAT only until a client asks (REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL, SRn_*).
GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (M.MAVLINK_MSG_ID_RAW_IMU, M.MAVLINK_MSG_ID_SCALED_PRESSURE),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_POWER_STATUS, M.MAVLINK_MSG_ID_MEMINFO,
        M.MAVLINK_MSG_ID_MISSION_CURRENT, M.MAVLINK_MSG_ID_GPS_RAW_INT,
        M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT, M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT),
    M.MAV_DATA_STREAM_RC_CHANNELS: (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
                                    M.MAVLINK_MSG_ID_RC_CHANNELS),
    M.MAV_DATA_STREAM_RAW_CONTROLLER: (),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                 M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_SIMSTATE,
                               M.MAVLINK_MSG_ID_AHRS2),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (
        M.MAVLINK_MSG_ID_AHRS, M.MAVLINK_MSG_ID_WIND, M.MAVLINK_MSG_ID_SYSTEM_TIME,
        M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        M.MAVLINK_MSG_ID_VIBRATION),
}
SRN_DEFAULT_HZ: dict[int, float] = dict.fromkeys(GROUPS, 0.0)
# The stub's earlier fixed set (profile "minimal"): GLOBAL_POSITION_INT at telemetry_rate_hz.
MINIMAL_S: dict[int, float] = {
    M.MAVLINK_MSG_ID_ATTITUDE: 0.25, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
}
# Also settable by SET_MESSAGE_INTERVAL though in no group (Copter sends them on request);
# ADSB_VEHICLE's stream (MAVn_ADSB) is 0 on every link until a client asks.
ON_REQUEST = (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_HOME_POSITION,
              M.MAVLINK_MSG_ID_ADSB_VEHICLE)

class ArduCopter(Autopilot):
    """ArduCopter's rules (see module doc)."""

    kind = Personality.ARDUPILOT
    mav_autopilot = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    boot_mode = FlightMode.STABILIZE
    setpoint_frames = frozenset({M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED,
                                 M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED})
    armable = frozenset({FlightMode.STABILIZE, FlightMode.GUIDED, FlightMode.LOITER})
    refusal = RESULT_FAILED  # ArduPilot refuses with 4 and a "Arm: ..." STATUSTEXT
    version_word = VERSION_WORD

    # Measured on ArduCopter SITL: uploads ask with MISSION_REQUEST (40) (mavlink-facts.md).
    mission_request_id = M.MAVLINK_MSG_ID_MISSION_REQUEST
    # Measured on ArduCopter SITL: item 0 is home; MISSION_CURRENT's total excludes it.
    mission_home_item = True
    # Measured on ArduCopter SITL: ADSB_VEHICLE on a link only once it asked (tests/probes.py).
    adsb_on_request = True

    def __init__(self, cfg: StubConfig) -> None:
        super().__init__(cfg)
        self.takeoff_ready_s = cfg.takeoff_ready_s
        self.fillers = wire.ardupilot_fillers()
        self.profile = cfg.ardupilot_stream

    # --- modes ------------------------------------------------------------------------
    def custom_mode(self, mode: FlightMode) -> int:
        return NUMBERS.get(mode, 0)

    def mode_name(self, mode: FlightMode) -> str:
        return mode.value

    def decode_mode(self, custom_mode: int) -> FlightMode | None:
        return MODES.get(custom_mode)

    def mode_word(self, p: tuple[float, ...]) -> int:
        return int(p[1])

    # --- parameters, streams ----------------------------------------------------------
    def default_params(self, system_id: int) -> dict[str, float]:
        c = self.cfg
        return {
            "SYSID_THISMAV": float(system_id),
            "GUID_TIMEOUT": c.guided_timeout_s,
            "DISARM_DELAY": c.disarm_without_takeoff_s,
            "RTL_ALT": RTL_ALT_CM,
            "WPNAV_SPEED": WPNAV_SPEED_MPS * 100.0,
            "LAND_SPEED": LAND_SPEED_CMS,
            "FENCE_ENABLE": 0.0,
        }

    def stream_defaults(self) -> dict[int, float]:
        d = {M.MAVLINK_MSG_ID_HEARTBEAT: HEARTBEAT_INTERVAL_S}
        if self.profile == "minimal":
            d.update(MINIMAL_S)
            d[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = 1.0 / self.cfg.telemetry_rate_hz
            return d
        for group, hz in SRN_DEFAULT_HZ.items():
            for mid in GROUPS[group]:
                d[mid] = 1.0 / hz if hz > 0.0 else 0.0
        return d

    def streamable(self) -> frozenset[int]:
        return frozenset(self.stream_defaults()) | frozenset(ON_REQUEST) \
            | {mid for g in GROUPS.values() for mid in g}

    def sys_status_bits(self, v: VehicleState) -> tuple[int, int, int]:
        present, enabled, health = super().sys_status_bits(v)
        # AC_Fence: present with the default FENCE_TYPE, enabled by FENCE_ENABLE, healthy
        # while not breached (the stub never breaches). MAVProxy reads a missing health
        # bit as "fence breach".
        fence = M.MAV_SYS_STATUS_GEOFENCE
        enabled |= fence if v.params.get("FENCE_ENABLE", 0.0) >= 0.5 else 0
        return present | fence, enabled, health | fence

    # --- behaviour ----------------------------------------------------------------------
    def disarm_delay_s(self, params: dict[str, float]) -> float:
        return params.get("DISARM_DELAY", self.cfg.disarm_without_takeoff_s)

    def rtl_alt_m(self, params: dict[str, float]) -> float:
        return params.get("RTL_ALT", RTL_ALT_CM) / 100.0

    def accepts_setpoints(self, v: VehicleState) -> bool:
        if v.mode is not FlightMode.GUIDED or not v.armed:
            return False
        # On the ground ArduCopter ignores them until a take-off (a setpoint during the
        # climb replaces it, as the guided sub-mode switch does).
        return v.flight.flying() or v.flight.guidance is Guidance.TAKEOFF

    def arm_refusal(self, v: VehicleState) -> str:
        if v.readiness is Readiness.NO_ESTIMATE:
            return "Arm: Need Position Estimate"  # an arm command's checks say "Arm:"
        if v.mode not in self.armable:
            return "Arm: Mode not armable"
        return ""

    def takeoff(self, v: VehicleState, c: Command, now_s: float) -> int:
        """param7 = metres above home; params 5-6 ignored. Refused (4) without an answer text."""
        alt = c.p[6]
        if v.mode is not FlightMode.GUIDED or not v.armed or v.home_enu is None:
            return RESULT_FAILED
        if v.readiness is not Readiness.READY:
            return RESULT_FAILED  # measured: refused for a while after arming works
        if v.flight.took_off or not math.isfinite(alt) or alt <= 0.0:
            return RESULT_FAILED
        v.flight.climb_to(float(v.home_enu[2]) + alt)
        return RESULT_ACCEPTED

    def tick(self, v: VehicleState, now_s: float) -> None:
        f = v.flight
        if f.guidance is Guidance.VELOCITY and not f.sp_timed_out \
                and now_s - v.last_setpoint_s > v.params.get("GUID_TIMEOUT",
                                                              self.cfg.guided_timeout_s):
            f.zero_velocity()  # GUID_TIMEOUT: the velocity target is zeroed; it brakes

    # --- commands and messages only ArduPilot has ----------------------------------------
    def command(self, v: VehicleState, peer: Peer, c: Command, now_s: float) -> int | None:
        p = c.p
        if c.command == M.MAV_CMD_DO_CHANGE_SPEED:
            # param1 speed type (0 air, 1 ground, 2 climb, 3 descent), param2 m/s (> 0).
            if not (math.isfinite(p[1]) and p[1] > 0.0):
                return RESULT_FAILED
            if p[0] in (0.0, 1.0):
                v.flight.speed_mps = float(p[1])
                v.params["WPNAV_SPEED"] = float(p[1]) * 100.0
            return RESULT_ACCEPTED
        if c.command == M.MAV_CMD_CONDITION_YAW:
            # param1 angle deg [0, 360], param2 deg/s, param3 direction, param4 0 abs / 1 rel.
            if not (0.0 <= p[0] <= 360.0 and p[3] in (0.0, 1.0)):
                return RESULT_FAILED
            f = v.flight
            ang = math.radians(p[0])
            f.yaw_target = wrap(f.yaw + (-ang if p[2] < 0 else ang)) if p[3] == 1.0 \
                else wrap(ang)
            f.auto_yaw = False
            return RESULT_ACCEPTED
        if c.command == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(v, c, now_s)
        return None

    def _reposition(self, v: VehicleState, c: Command, now_s: float) -> int:
        """Fly to lat/lon/alt in GUIDED (or switch to it with the CHANGE_MODE flag)."""
        p = c.p
        change = int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE if math.isfinite(p[1]) else 0
        if v.mode is not FlightMode.GUIDED and not change:
            return RESULT_DENIED
        lat, lon, alt = p[4], p[5], p[6]
        if not all(math.isfinite(x) for x in (lat, lon, alt)) or (lat == 0.0 and lon == 0.0) \
                or abs(lat) > 90.0 or abs(lon) > 180.0:
            return RESULT_DENIED  # Location::sanitize would replace it: refused
        # COMMAND_LONG is read as COMMAND_INT in MAV_FRAME_GLOBAL (AMSL), as ArduPilot does.
        frame = M.MAV_FRAME_GLOBAL if c.frame is None else c.frame
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            amsl = alt
        elif frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            amsl = v.home_amsl_m() + alt
        else:
            return RESULT_DENIED
        if not v.armed or not v.flight.flying() or v.home_enu is None:
            return RESULT_FAILED  # guided set_destination needs a flying vehicle
        if v.mode is not FlightMode.GUIDED:
            v.set_mode(FlightMode.GUIDED, now_s)
        enu = v.world.frame.from_geodetic(np.array([lat]), np.array([lon]), np.array([amsl]))
        e, n, u = (float(x) for x in np.asarray(enu).reshape(3))
        ground = float(v.world.ground[v.index])
        v.flight.go_to((e, n, max(u, ground + LANDED_HEIGHT_M)))
        return RESULT_ACCEPTED

    def message(self, v: VehicleState, peer: Peer, msg: Any, now_s: float) -> bool:
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            self._request_data_stream(v, peer, msg, now_s)
            return True
        return False

    def _request_data_stream(self, v: VehicleState, peer: Peer, msg: Any, now_s: float) -> None:
        """Set a group's rate on this link (ALL: every group); ArduPilot sends no answer."""
        if msg.start_stop not in (0, 1):
            return
        hz = float(msg.req_message_rate) if msg.start_stop else 0.0
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            groups = list(GROUPS)
        elif msg.req_stream_id in GROUPS:
            groups = [msg.req_stream_id]
        else:
            return
        for g in groups:
            for mid in GROUPS[g]:
                peer.intervals[mid] = 1.0 / hz if hz > 0.0 else 0.0
                peer.due[mid] = now_s
        peer.next_due = now_s
