"""Decoded MAVLink messages become our own frozen dataclasses in SI units, here and nowhere else;
hostile values are refused with a counted reason (RejectedError).

Part of the sans-IO MAVLink core (companion.mavlink re-exports every name).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from companion.mavlink_defs import (
    MAV_AUTOPILOT_INVALID,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MISSION_IDS,
    MSG_ADSB_VEHICLE,
    MSG_COMMAND_ACK,
    MSG_GLOBAL_POSITION_INT,
    MSG_HEARTBEAT,
    MSG_MISSION_ACK,
    MSG_MISSION_COUNT,
    MSG_MISSION_CURRENT,
    MSG_STATUSTEXT,
    accepts_setpoints,
    mode_name,
)

# --- Events: our own frozen dataclasses, SI units --------------------------------------------


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT (#0) of one component; mode and armed state decoded."""

    sysid: int
    compid: int
    autopilot: int
    type: int
    base_mode: int
    custom_mode: int
    system_status: int
    armed: bool
    mode_name: str

    @property
    def is_autopilot(self) -> bool:
        """True for a flight controller (not a GCS or another companion)."""
        return self.autopilot != MAV_AUTOPILOT_INVALID

    @property
    def accepts_setpoints(self) -> bool:
        """True when armed and in GUIDED (ArduPilot) or OFFBOARD (PX4)."""
        return self.armed and accepts_setpoints(self.autopilot, self.custom_mode)


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT (#33) in degrees, metres and NED m/s."""

    sysid: int
    compid: int
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float  # above MSL
    rel_alt_m: float  # above home
    vel_ned_mps: tuple[float, float, float]
    hdg_rad: float | None


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK (#77)."""

    sysid: int
    compid: int
    command: int
    result: int
    target_system: int
    target_component: int


@dataclass(frozen=True, slots=True)
class StatusText:
    """STATUSTEXT (#253): severity (0 emergency .. 7 debug) and text."""

    sysid: int
    compid: int
    severity: int
    text: str


# ADSB_VEHICLE (#246) flags (mavlink-facts.md "Manned traffic"): which fields are valid.
ADSB_FLAGS_VALID_COORDS = 0x01
ADSB_FLAGS_VALID_ALTITUDE = 0x02
ADSB_FLAGS_VALID_HEADING = 0x04
ADSB_FLAGS_VALID_VELOCITY = 0x08
ADSB_MAX_ICAO = 0xFFFFFF  # a 24-bit address
ADSB_MAX_HEADING_CDEG = 36000


@dataclass(frozen=True, slots=True)
class AdsbVehicle:
    """ADSB_VEHICLE (#246): one manned aircraft heard by a vehicle; SI units, None if invalid.

    Position and altitude are WGS-84 degrees and metres above MSL; heading is the course
    over ground (radians clockwise from north); speeds in m/s, vertical positive up.
    """

    sysid: int  # the vehicle whose receiver heard it
    compid: int
    icao: int
    lat_deg: float | None
    lon_deg: float | None
    alt_m: float | None
    heading_rad: float | None
    speed_h_mps: float | None
    climb_mps: float | None
    callsign: str
    emitter_type: int
    tslc_s: int  # seconds since the receiver last heard the aircraft
    flags: int
    squawk: int




@dataclass(frozen=True, slots=True)
class MissionCount:
    """MISSION_COUNT (#44): how many items of ``mission_type`` the autopilot holds."""

    sysid: int
    compid: int
    target_system: int
    count: int
    mission_type: int


@dataclass(frozen=True, slots=True)
class MissionItem:
    """MISSION_ITEM_INT (#73): one item, x/y in degrees, z in metres (in ``frame``)."""

    sysid: int
    compid: int
    target_system: int
    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    lat_deg: float
    lon_deg: float
    z_m: float
    mission_type: int


@dataclass(frozen=True, slots=True)
class MissionAck:
    """MISSION_ACK (#47): ``result`` 0 accepted, else a MAV_MISSION_RESULT refusal."""

    sysid: int
    compid: int
    target_system: int
    result: int
    mission_type: int


@dataclass(frozen=True, slots=True)
class MissionCurrent:
    """MISSION_CURRENT (#42): the item flown and the mission's length (a change: re-download)."""

    sysid: int
    compid: int
    seq: int
    total: int


MissionEvent = MissionCount | MissionItem | MissionAck | MissionCurrent
Event = Heartbeat | GlobalPosition | CommandAck | StatusText | AdsbVehicle | MissionEvent
MAX_MISSION_ITEMS = 10_000  # a larger count is refused (uint16 on the wire; no real plan is near)
MISSION_TYPES = (0, 1, 2)  # mission, fence, rally

# Plausibility limits for telemetry (reject, count, never crash).
MAX_ABS_ALT_M = 100_000.0
MAX_ABS_SPEED_MPS = 200.0
MAX_ABS_TRAFFIC_SPEED_MPS = 400.0  # manned aircraft (hor_velocity tops out at 655 m/s)


class RejectedError(ValueError):
    """A decoded message carried values we refuse to act on; ``reason`` is the counter key."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def position_event(sysid: int, compid: int, time_boot_ms: int, lat_e7: int, lon_e7: int,
                   alt_mm: int, rel_alt_mm: int, vx_cms: int, vy_cms: int, vz_cms: int,
                   hdg_cdeg: int) -> GlobalPosition:
    """GLOBAL_POSITION_INT's wire fields (integer units) as a GlobalPosition in SI units.

    Raises RejectedError for a position before the first fix or a value out of range.
    """
    if lat_e7 == 0 and lon_e7 == 0:
        raise RejectedError("position_no_fix")  # ArduPilot sends 0, 0 before the first fix
    lat = lat_e7 * 1e-7
    lon = lon_e7 * 1e-7
    alt = alt_mm * 1e-3
    rel = rel_alt_mm * 1e-3
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise RejectedError("position_latlon_range")
    if abs(alt) > MAX_ABS_ALT_M or abs(rel) > MAX_ABS_ALT_M:
        raise RejectedError("position_alt_range")
    vel = (vx_cms * 0.01, vy_cms * 0.01, vz_cms * 0.01)  # cm/s NED -> m/s NED
    if max(abs(vx_cms), abs(vy_cms), abs(vz_cms)) * 0.01 > MAX_ABS_SPEED_MPS:
        raise RejectedError("position_speed_range")
    hdg = None if hdg_cdeg == 65535 or hdg_cdeg > 36000 else math.radians(hdg_cdeg * 0.01)
    return GlobalPosition(sysid, compid, time_boot_ms, lat, lon, alt, rel, vel, hdg)


def adsb_event(sysid: int, compid: int, icao: int, lat_e7: int, lon_e7: int, alt_mm: int,
               heading_cdeg: int, hor_cms: int, ver_cms: int, callsign: bytes | str,
               emitter_type: int, tslc_s: int, flags: int, squawk: int) -> AdsbVehicle:
    """ADSB_VEHICLE's wire fields (integer units) as an AdsbVehicle in SI units.

    A field whose flag is clear is None; a flagged field out of range rejects the report
    (RejectedError), as does a report without a valid position or an ICAO address of 0.
    """
    if not 0 < icao <= ADSB_MAX_ICAO:
        raise RejectedError("adsb_icao_range")
    if not flags & ADSB_FLAGS_VALID_COORDS:
        raise RejectedError("adsb_no_position")  # nothing to avoid without a position
    lat, lon = lat_e7 * 1e-7, lon_e7 * 1e-7
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise RejectedError("adsb_latlon_range")
    alt = None
    if flags & ADSB_FLAGS_VALID_ALTITUDE:
        alt = alt_mm * 1e-3
        if abs(alt) > MAX_ABS_ALT_M:
            raise RejectedError("adsb_alt_range")
    hdg = None
    if flags & ADSB_FLAGS_VALID_HEADING:
        if heading_cdeg >= ADSB_MAX_HEADING_CDEG:
            raise RejectedError("adsb_heading_range")
        hdg = math.radians(heading_cdeg * 0.01)
    speed = climb = None
    if flags & ADSB_FLAGS_VALID_VELOCITY:
        speed, climb = hor_cms * 0.01, ver_cms * 0.01
        if speed > MAX_ABS_TRAFFIC_SPEED_MPS or abs(climb) > MAX_ABS_TRAFFIC_SPEED_MPS:
            raise RejectedError("adsb_speed_range")
    raw = callsign.encode("latin-1", "replace") if isinstance(callsign, str) else bytes(callsign)
    text = raw.split(b"\x00", 1)[0].decode("ascii", "replace").strip()
    return AdsbVehicle(sysid, compid, icao, lat, lon, alt, hdg, speed, climb, text,
                       emitter_type, tslc_s, flags, squawk)


def convert(msg: Any) -> Event | None:
    """Turn a decoded pymavlink message into an event; raise RejectedError for hostile values."""
    mid = msg.get_msgId()
    sysid = msg.get_srcSystem()
    compid = msg.get_srcComponent()
    if mid == MSG_GLOBAL_POSITION_INT:
        return position_event(sysid, compid, msg.time_boot_ms, msg.lat, msg.lon, msg.alt,
                              msg.relative_alt, msg.vx, msg.vy, msg.vz, msg.hdg)
    if mid == MSG_HEARTBEAT:
        armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        return Heartbeat(
            sysid, compid, msg.autopilot, msg.type, msg.base_mode, msg.custom_mode,
            msg.system_status, armed, mode_name(msg.autopilot, msg.custom_mode),
        )
    if mid == MSG_COMMAND_ACK:
        return CommandAck(
            sysid, compid, msg.command, msg.result,
            getattr(msg, "target_system", 0), getattr(msg, "target_component", 0),
        )
    if mid in MISSION_IDS:
        return _mission_event(mid, sysid, compid, msg)
    if mid == MSG_ADSB_VEHICLE:
        return adsb_event(sysid, compid, msg.ICAO_address, msg.lat, msg.lon, msg.altitude,
                          msg.heading, msg.hor_velocity, msg.ver_velocity, msg.callsign,
                          msg.emitter_type, msg.tslc, msg.flags, msg.squawk)
    if mid == MSG_STATUSTEXT:
        raw = msg.text
        text = raw.decode("utf-8", "replace") if isinstance(raw, bytes | bytearray) else str(raw)
        return StatusText(sysid, compid, msg.severity, text.rstrip("\x00"))
    return None


def _mission_event(mid: int, sysid: int, compid: int, msg: Any) -> MissionEvent:
    """The mission protocol's frames as events; RejectedError for values out of range."""
    if mid == MSG_MISSION_CURRENT:
        total = getattr(msg, "total", 0)
        return MissionCurrent(sysid, compid, msg.seq, 0 if total == 65535 else total)
    mtype = getattr(msg, "mission_type", 0)
    if mtype not in MISSION_TYPES:
        raise RejectedError("mission_type_unknown")
    if mid == MSG_MISSION_COUNT:
        if msg.count > MAX_MISSION_ITEMS:
            raise RejectedError("mission_count_range")
        return MissionCount(sysid, compid, msg.target_system, msg.count, mtype)
    if mid == MSG_MISSION_ACK:
        return MissionAck(sysid, compid, msg.target_system, msg.type, mtype)
    params = (msg.param1, msg.param2, msg.param3, msg.param4)
    if not finite(msg.z):
        raise RejectedError("mission_item_nonfinite")
    lat, lon = msg.x * 1e-7, msg.y * 1e-7
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise RejectedError("mission_item_latlon_range")
    if abs(msg.z) > MAX_ABS_ALT_M:
        raise RejectedError("mission_item_alt_range")
    return MissionItem(sysid, compid, msg.target_system, msg.seq, msg.frame, msg.command,
                       params, lat, lon, float(msg.z), mtype)
