"""The PX4 personality (main, SIH quadrotor): mode words, streams per link mode, take-off, OFFBOARD.

Sources: the facts file (measured on PX4 SITL: stream load of the onboard link, NAV_TAKEOFF
forms, armable ~2 s after boot), PX4's mavlink_main.cpp (per-mode default stream rates),
px4-rc.mavlink (the SITL GCS link's 50 Hz streams), navigator takeoff.cpp ("Already higher
than takeoff altitude"), commander (OFFBOARD entry, COM_OF_LOSS_T failsafe).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import StubConfig
from sitl_stub import wire
from sitl_stub.autopilot import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_TEMPORARILY_REJECTED,
    Autopilot,
    Command,
    FlightMode,
    Personality,
    Readiness,
    VehicleState,
)
from sitl_stub.flight import ON_GROUND

M = mavlink

MAIN_MANUAL, MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 1, 3, 4, 6
SUB_TAKEOFF, SUB_LOITER, SUB_RTL, SUB_LAND = 2, 3, 5, 6
MODES: dict[tuple[int, int], FlightMode] = {
    (MAIN_MANUAL, 0): FlightMode.STABILIZE,
    (MAIN_POSCTL, 0): FlightMode.POSCTL,
    (MAIN_AUTO, SUB_TAKEOFF): FlightMode.TAKEOFF,
    (MAIN_AUTO, SUB_LOITER): FlightMode.LOITER,
    (MAIN_AUTO, SUB_RTL): FlightMode.RTL,
    (MAIN_AUTO, SUB_LAND): FlightMode.LAND,
    (MAIN_OFFBOARD, 0): FlightMode.GUIDED,
}
WORDS = {m: k for k, m in MODES.items()}
NAMES = {FlightMode.STABILIZE: "MANUAL", FlightMode.POSCTL: "POSCTL",
         FlightMode.TAKEOFF: "TAKEOFF", FlightMode.LOITER: "HOLD", FlightMode.RTL: "RTL",
         FlightMode.LAND: "LAND", FlightMode.GUIDED: "OFFBOARD"}

MIS_TAKEOFF_ALT_M = 2.5  # MIS_TAKEOFF_ALT default: NaN param7 climbs this far above home
RTL_RETURN_ALT_M = 30.0  # RTL_RETURN_ALT default
OFFBOARD_STREAM_S = 1.0  # OFFBOARD accepted once setpoints (> 2 Hz) have streamed this long
# Measured: after a take-off it did not climb for (target below it) PX4 sat in AUTO.TAKEOFF
# on the ground and the land detector disarmed it ~10 s later.
NO_CLIMB_DISARM_S = 10.0
VERSION_WORD = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0 official

_ID = {n: getattr(M, f"MAVLINK_MSG_ID_{n}") for n in (
    "HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "HIGHRES_IMU", "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED", "ODOMETRY", "TIMESYNC", "ALTITUDE", "DISTANCE_SENSOR",
    "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW", "SYS_STATUS",
    "EXTENDED_SYS_STATE", "ESTIMATOR_STATUS", "BATTERY_STATUS", "HOME_POSITION", "SYSTEM_TIME",
    "SCALED_PRESSURE", "VIBRATION", "GPS_RAW_INT", "RC_CHANNELS")}

# Default rates (Hz) per MAVLink link mode. "onboard" (offboard link, udp 14540+i): the
# first twelve as measured on SITL (~400 msg/s, ~24 kB/s); the low-rate rest from
# mavlink_main.cpp MAVLINK_MODE_ONBOARD.
ONBOARD_HZ: dict[str, float] = {
    "ATTITUDE": 100.0, "GLOBAL_POSITION_INT": 50.0, "HIGHRES_IMU": 50.0,
    "ATTITUDE_QUATERNION": 50.0, "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0,
    "TIMESYNC": 10.0, "ALTITUDE": 10.0, "DISTANCE_SENSOR": 10.0, "ATTITUDE_TARGET": 10.0,
    "POSITION_TARGET_LOCAL_NED": 10.0, "SERVO_OUTPUT_RAW": 10.0,
    "HEARTBEAT": 1.0, "SYS_STATUS": 5.0, "EXTENDED_SYS_STATE": 5.0, "ESTIMATOR_STATUS": 1.0,
    "BATTERY_STATUS": 0.5, "HOME_POSITION": 0.5, "SYSTEM_TIME": 1.0, "SCALED_PRESSURE": 1.0,
    "VIBRATION": 0.5, "GPS_RAW_INT": 1.0,
}
# "normal" (SITL GCS link, udp 18570+i): MAVLINK_MODE_NORMAL plus px4-rc.mavlink's 50 Hz
# streams and RC_CHANNELS 20 Hz (measured: GLOBAL_POSITION_INT ~50 Hz there).
NORMAL_HZ: dict[str, float] = {
    "GLOBAL_POSITION_INT": 50.0, "LOCAL_POSITION_NED": 50.0, "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 50.0, "POSITION_TARGET_LOCAL_NED": 50.0,
    "SERVO_OUTPUT_RAW": 50.0, "RC_CHANNELS": 20.0, "HEARTBEAT": 1.0, "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "GPS_RAW_INT": 1.0, "ALTITUDE": 1.0, "BATTERY_STATUS": 0.5, "HOME_POSITION": 0.5,
    "ESTIMATOR_STATUS": 0.5, "VIBRATION": 0.1, "SYSTEM_TIME": 1.0,
}
# "minimal": the stub's earlier fixed set; GLOBAL_POSITION_INT at telemetry_rate_hz.
MINIMAL_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0, "ATTITUDE": 4.0, "SYS_STATUS": 1.0, "GPS_RAW_INT": 1.0,
    "EXTENDED_SYS_STATE": 1.0, "GLOBAL_POSITION_INT": 0.0,
}
PROFILES = {"onboard": ONBOARD_HZ, "normal": NORMAL_HZ, "minimal": MINIMAL_HZ}


def px4_custom_mode(main: int, sub: int) -> int:
    """PX4's custom_mode word: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


def profile_intervals(profile: str, telemetry_rate_hz: float) -> dict[int, float]:
    """Message id -> default interval (s) of a PX4 stream profile."""
    rates = dict(PROFILES[profile])
    if profile == "minimal":
        rates["GLOBAL_POSITION_INT"] = telemetry_rate_hz
    return {_ID[name]: 1.0 / hz for name, hz in rates.items() if hz > 0.0}


class Px4(Autopilot):
    """PX4's rules (see module doc)."""

    kind = Personality.PX4
    mav_autopilot = M.MAV_AUTOPILOT_PX4
    boot_mode = FlightMode.LOITER  # AUTO.LOITER (HOLD)
    setpoint_frames = frozenset({M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED})
    armable = frozenset({FlightMode.STABILIZE, FlightMode.POSCTL, FlightMode.LOITER,
                         FlightMode.GUIDED, FlightMode.TAKEOFF})
    refusal = RESULT_DENIED
    takeoff_ready_s = 0.0  # armable and able to take off once the estimate exists
    # Real sensor and estimator values are never exactly zero, so PX4's frames are full
    # length; the stub's noise-free zeros must not shrink the measured ~24 kB/s.
    truncate_payloads = False
    mission_empty_total = 0xFFFF  # measured: MISSION_CURRENT total with no mission
    version_word = VERSION_WORD

    def __init__(self, cfg: StubConfig) -> None:
        super().__init__(cfg)
        self.fillers = wire.px4_fillers()
        self._defaults = profile_intervals(cfg.px4_stream, cfg.telemetry_rate_hz)
        self._streamable = frozenset(_ID.values()) | frozenset(self.fillers) \
            | {M.MAVLINK_MSG_ID_MISSION_CURRENT}
        self.no_climb_since: float | None = None

    def reset(self) -> None:
        self.no_climb_since = None

    # --- modes ------------------------------------------------------------------------
    def custom_mode(self, mode: FlightMode) -> int:
        main, sub = WORDS.get(mode, (0, 0))
        return px4_custom_mode(main, sub)

    def mode_name(self, mode: FlightMode) -> str:
        return NAMES.get(mode, mode.value)

    def decode_mode(self, custom_mode: int) -> FlightMode | None:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return MODES.get((main, sub if main == MAIN_AUTO else 0))

    def mode_word(self, p: tuple[float, ...]) -> int:
        return px4_custom_mode(int(p[1]) & 0xFF, int(p[2]) & 0xFF)

    def can_enter(self, v: VehicleState, mode: FlightMode, now_s: float) -> int:
        if mode is FlightMode.GUIDED and v.armed:  # measured: disarmed, accepted without a stream
            streaming = now_s - v.last_setpoint_s <= self.setpoint_gap_s
            if not streaming or now_s - v.stream_start_s < OFFBOARD_STREAM_S:
                v.statustext("Offboard denied: no setpoint stream", M.MAV_SEVERITY_WARNING)
                return RESULT_DENIED
        if mode is FlightMode.TAKEOFF and v.mode is not FlightMode.TAKEOFF:
            nan = math.nan
            return self.takeoff(v, Command(M.MAV_CMD_NAV_TAKEOFF, (nan,) * 7, None, None), now_s)
        return RESULT_ACCEPTED

    # --- parameters, streams ----------------------------------------------------------
    def default_params(self, system_id: int) -> dict[str, float]:
        c = self.cfg
        return {
            "MAV_SYS_ID": float(system_id),
            "COM_OF_LOSS_T": c.offboard_loss_s,
            "COM_DISARM_PRFLT": c.disarm_without_takeoff_s,
            "MIS_TAKEOFF_ALT": MIS_TAKEOFF_ALT_M,
            "RTL_RETURN_ALT": RTL_RETURN_ALT_M,
        }

    def stream_defaults(self) -> dict[int, float]:
        return dict(self._defaults)

    def sys_status_bits(self, v: VehicleState) -> tuple[int, int, int]:
        present, enabled, health = super().sys_status_bits(v)
        # health_report's geofence component (GF_ACTION default: hold): present, enabled,
        # healthy while not breached (the stub never breaches).
        fence = M.MAV_SYS_STATUS_GEOFENCE
        return present | fence, enabled | fence, health | fence

    def streamable(self) -> frozenset[int]:
        return self._streamable

    # --- behaviour ----------------------------------------------------------------------
    def disarm_delay_s(self, params: dict[str, float]) -> float:
        if self.no_climb_since is not None:
            return math.inf  # the land detector's timer (tick) decides instead
        return params.get("COM_DISARM_PRFLT", self.cfg.disarm_without_takeoff_s)

    def rtl_alt_m(self, params: dict[str, float]) -> float:
        return params.get("RTL_RETURN_ALT", RTL_RETURN_ALT_M)

    def accepts_setpoints(self, v: VehicleState) -> bool:
        return v.mode is FlightMode.GUIDED and v.armed  # OFFBOARD flies from the ground too

    def arm_refusal(self, v: VehicleState) -> str:
        if v.readiness is Readiness.NO_ESTIMATE:
            return "Arming denied: no valid position estimate"
        if v.mode not in self.armable:
            return "Arm: Mode not armable"
        return ""

    def refuse_arm(self, v: VehicleState, why: str) -> int:
        # Measured on SIH: before the estimate the arm command gets TEMPORARILY_REJECTED (1)
        # and no STATUSTEXT; other refusals are DENIED with a text.
        if v.readiness is Readiness.NO_ESTIMATE:
            return RESULT_TEMPORARILY_REJECTED
        return v.refuse(why)

    def unknown_mode(self, v: VehicleState, custom_mode: int) -> int:
        # Measured: commander answers a main mode it does not know with ACCEPTED and stays
        # where it is (the transition is "not changed", which is not a refusal).
        return RESULT_ACCEPTED

    def takeoff(self, v: VehicleState, c: Command, now_s: float) -> int:
        """param5/6 target lat/lon (NaN: here), param7 altitude AMSL (NaN: MIS_TAKEOFF_ALT).

        The navigator clamps an altitude below the current one to the current one: accepted,
        AUTO.TAKEOFF, no climb, disarmed by the land detector. The stub climbs over where it
        is and never flies towards the target lat/lon.
        """
        if not v.armed:
            # Measured: accepted while disarmed; the mode becomes AUTO.TAKEOFF, nothing climbs.
            v.mode = FlightMode.TAKEOFF
            return RESULT_ACCEPTED
        if v.home_enu is None:
            return v.refuse("Takeoff denied: no home position")
        alt = c.p[6]
        f = v.flight
        here_amsl = float(v.world.frame.to_geodetic(f.pos)[2])
        if math.isfinite(alt):
            target_amsl = float(alt)
        else:
            target_amsl = v.home_amsl_m() + v.params.get("MIS_TAKEOFF_ALT", MIS_TAKEOFF_ALT_M)
            v.statustext("Using default takeoff altitude", M.MAV_SEVERITY_INFO)
        v.mode = FlightMode.TAKEOFF
        if target_amsl <= here_amsl:
            v.statustext("Already higher than takeoff altitude", M.MAV_SEVERITY_INFO)
            f.hold_here()
            self.no_climb_since = now_s if f.landed_state == ON_GROUND else None
        else:
            f.climb_to(float(f.pos[2]) + (target_amsl - here_amsl))
            self.no_climb_since = None
        return RESULT_ACCEPTED

    def on_takeoff_done(self, v: VehicleState, now_s: float) -> None:
        if v.mode is FlightMode.TAKEOFF:  # AUTO.TAKEOFF ends in AUTO.LOITER
            v.set_mode(FlightMode.LOITER, now_s)

    def tick(self, v: VehicleState, now_s: float) -> None:
        since = self.no_climb_since
        if since is not None and v.armed:
            if v.mode is not FlightMode.TAKEOFF or v.flight.landed_state != ON_GROUND:
                self.no_climb_since = None
            elif now_s - since >= NO_CLIMB_DISARM_S:
                self.no_climb_since = None
                v.disarm("Disarmed by land detector")
        loss_s = v.params.get("COM_OF_LOSS_T", self.cfg.offboard_loss_s)
        if v.mode is FlightMode.GUIDED and v.armed and now_s - v.last_setpoint_s > loss_s:
            # COM_OBL_RC_ACT's default with no RC, measured on SIH: straight to Return.
            v.statustext("Failsafe: offboard signal lost, returning", M.MAV_SEVERITY_WARNING)
            v.set_mode(FlightMode.RTL, now_s)
