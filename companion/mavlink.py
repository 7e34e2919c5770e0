"""Sans-IO MAVLink core: bytes in, events out; commands in, bytes out. No sockets, no clock.

pymavlink is used as a codec only. A small frame splitter in front of it finds frame
boundaries, peeks at the message id in the header and drops what the daemon does not use
before pymavlink spends any time on it. Decoded messages become frozen dataclasses in SI
units here and nowhere else; hostile values are rejected with a counted reason.
"""

from __future__ import annotations

import hashlib
import logging
import math
import struct
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import IntEnum
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

# pymavlink is a codec here. Its logger reports signing streams at INFO ("new stream", "old
# timestamp") for every frame it refuses: our counters carry the same facts, rate-limited, so
# nothing of pymavlink's goes into the service's log.
logging.getLogger("pymavlink").setLevel(logging.CRITICAL + 1)

# --- Wire format (MAVLink 1 and 2 serialisation) -------------------------------------------
STX_V1 = 0xFE
STX_V2 = 0xFD
HEADER_LEN_V1 = 6  # STX, len, seq, sysid, compid, msgid
HEADER_LEN_V2 = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid (3 bytes LE)
CRC_LEN = 2
SIGNATURE_LEN = 13  # link id, 48-bit timestamp, 48-bit signature
IFLAG_SIGNED = 0x01
MAX_BUFFER_BYTES = 64 * 1024  # a peer that sends only partial frames cannot grow us past this

HEADER_V2 = struct.Struct("<BBBBBBBHB")  # STX, len, incompat, compat, seq, sysid, compid, msgid
CRC = struct.Struct("<H")
SIGN_LINK_TS = struct.Struct("<BQ")  # link id + timestamp; the top two bytes are cut off

# --- Message ids ----------------------------------------------------------------------------
MSG_HEARTBEAT = 0
MSG_GLOBAL_POSITION_INT = 33
MSG_COMMAND_ACK = 77
MSG_ADSB_VEHICLE = 246
MSG_STATUSTEXT = 253
# The mission protocol (mavlink-facts.md, "Mission protocol"): what a download reads.
MSG_MISSION_REQUEST = 40
MSG_MISSION_CURRENT = 42
MSG_MISSION_REQUEST_LIST = 43
MSG_MISSION_COUNT = 44
MSG_MISSION_ACK = 47
MSG_MISSION_REQUEST_INT = 51
MSG_MISSION_ITEM_INT = 73
MISSION_IDS: frozenset[int] = frozenset(
    {MSG_MISSION_CURRENT, MSG_MISSION_COUNT, MSG_MISSION_ACK, MSG_MISSION_ITEM_INT}
)
WANTED_IDS: frozenset[int] = frozenset(
    {MSG_HEARTBEAT, MSG_GLOBAL_POSITION_INT, MSG_COMMAND_ACK, MSG_ADSB_VEHICLE, MSG_STATUSTEXT}
) | MISSION_IDS
KNOWN_IDS: frozenset[int] = frozenset(mavlink.mavlink_map)

# --- Identity of the companion (mavlink-facts.md "Commands") --------------------------------
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_STATE_ACTIVE = 4
DAEMON_SYSTEM_ID = 250  # our own system id: not 255 (ground stations) nor a vehicle's

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# --- SET_POSITION_TARGET_LOCAL_NED (#84) ----------------------------------------------------
MAV_FRAME_LOCAL_NED = 1
TYPE_MASK_VELOCITY = 3527  # 0x0DC7: ignore position, accel, force, yaw, yaw rate
TYPE_MASK_VELOCITY_YAW = 2503  # 0x09C7: velocity + yaw

MSG_SET_POSITION_TARGET_LOCAL_NED = 84
_SETPOINT_MSG = mavlink.MAVLink_set_position_target_local_ned_message
SETPOINT_PAYLOAD = struct.Struct(_SETPOINT_MSG.native_format.decode())  # wire order
SETPOINT_CRC_EXTRA: int = _SETPOINT_MSG.crc_extra
# coordinate_frame, the payload's last byte, is never 0: a setpoint frame is never truncated.
SETPOINT_FRAME_BYTES = HEADER_LEN_V2 + SETPOINT_PAYLOAD.size + CRC_LEN
# The same frame as a numpy record (header, payload in wire order, CRC) for batch encoding.
_SETPOINT_RECORD = np.dtype([
    ("stx", "u1"), ("len", "u1"), ("incompat", "u1"), ("compat", "u1"), ("seq", "u1"),
    ("sysid", "u1"), ("compid", "u1"), ("msgid", "<u2"), ("msgid_hi", "u1"),
    ("time_boot_ms", "<u4"), ("pos", "<f4", 3), ("vel", "<f4", 3), ("acc", "<f4", 3),
    ("yaw", "<f4"), ("yaw_rate", "<f4"), ("type_mask", "<u2"), ("target_system", "u1"),
    ("target_component", "u1"), ("coordinate_frame", "u1"), ("crc", "<u2"),
])
assert _SETPOINT_RECORD.itemsize == SETPOINT_FRAME_BYTES
# Fewer setpoints than this for one peer are packed one by one (numpy's per-call cost).
BATCH_MIN_FRAMES = 8

# --- GLOBAL_POSITION_INT (#33), decoded here (the hot incoming message) ------------------------
_GPI_MSG = mavlink.MAVLink_global_position_int_message
GPI_PAYLOAD = struct.Struct(_GPI_MSG.native_format.decode())  # wire order = field order
GPI_CRC_EXTRA: int = _GPI_MSG.crc_extra
assert list(_GPI_MSG.orders) == list(range(len(_GPI_MSG.fieldnames)))

# --- Commands -------------------------------------------------------------------------------
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511


class MavResult(IntEnum):
    """MAV_RESULT of a COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6


# ArduCopter custom modes (mavlink-facts.md).
COPTER_MODES: dict[int, str] = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
    6: "RTL", 7: "CIRCLE", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS",
}
COPTER_GUIDED = 4
COPTER_LOITER = 5
COPTER_RTL = 6
COPTER_LAND = 9
COPTER_BRAKE = 17

# PX4: custom_mode = main << 16 | sub << 24.
PX4_MAIN_MODES: dict[int, str] = {
    1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
    7: "STABILIZED", 8: "RATTITUDE",
}
PX4_AUTO_SUB_MODES: dict[int, str] = {
    1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW",
    9: "PRECLAND",
}
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_AUTO_LOITER = 3  # AUTO sub mode: Hold


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """Return the PX4 custom_mode word for a main and sub mode."""
    return (main << 16) | (sub << 24)


def mode_name(autopilot: int, custom_mode: int) -> str:
    """Human name of a HEARTBEAT custom mode for ArduPilot or PX4 (``MODE(n)`` if unknown)."""
    if autopilot == MAV_AUTOPILOT_PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = PX4_MAIN_MODES.get(main, f"MAIN({main})")
        if main == PX4_MAIN_AUTO:
            return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, str(sub))}"
        return name
    return COPTER_MODES.get(custom_mode, f"MODE({custom_mode})")


def accepts_setpoints(autopilot: int, custom_mode: int) -> bool:
    """True in the mode where the autopilot obeys velocity targets: GUIDED or OFFBOARD."""
    if autopilot == MAV_AUTOPILOT_PX4:
        return ((custom_mode >> 16) & 0xFF) == PX4_MAIN_OFFBOARD
    return custom_mode == COPTER_GUIDED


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


def _finite(*values: float) -> bool:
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
    if not _finite(msg.z):
        raise RejectedError("mission_item_nonfinite")
    lat, lon = msg.x * 1e-7, msg.y * 1e-7
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise RejectedError("mission_item_latlon_range")
    if abs(msg.z) > MAX_ABS_ALT_M:
        raise RejectedError("mission_item_alt_range")
    return MissionItem(sysid, compid, msg.target_system, msg.seq, msg.frame, msg.command,
                       params, lat, lon, float(msg.z), mtype)


# --- Frame splitter --------------------------------------------------------------------------


@dataclass
class LinkCounters:
    """What a parser saw: frames, drops and rejections by reason (for STATUS= and logs)."""

    bytes_in: int = 0
    frames: int = 0
    wanted: int = 0  # frames of the ids we use, past the header: CRC-checked and decoded
    decoded: int = 0
    dropped_unwanted: int = 0
    unknown_id: int = 0
    bad_crc: int = 0
    bad_signature: int = 0
    garbage_bytes: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    signing: Counter[str] = field(default_factory=Counter)  # bad_signature by reason
    frames_out: int = 0

    def merge(self, other: LinkCounters) -> None:
        """Add another parser's counts to these."""
        for name in ("bytes_in", "frames", "wanted", "decoded", "dropped_unwanted", "unknown_id",
                     "bad_crc", "bad_signature", "garbage_bytes", "frames_out"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.rejected.update(other.rejected)
        self.signing.update(other.signing)


@dataclass(frozen=True, slots=True)
class Frame:
    """One complete frame as found on the wire (not yet decoded)."""

    msgid: int
    sysid: int
    compid: int
    signed: bool
    data: bytes
    offset: int  # where it started in the splitter's buffer (for a rescan after a bad CRC)


class FrameSplitter:
    """Find MAVLink 1/2 frame boundaries in a byte stream; drop unwanted ids without decoding."""

    def __init__(
        self, wanted: frozenset[int] = WANTED_IDS, counters: LinkCounters | None = None
    ) -> None:
        self.wanted = wanted
        self.counters = counters or LinkCounters()
        self._buf = bytearray()
        self._pos = 0

    def feed(self, data: bytes) -> None:
        """Append received bytes (frames are taken out with ``next_frame``)."""
        self.counters.bytes_in += len(data)
        if self._pos:
            del self._buf[: self._pos]
            self._pos = 0
        self._buf += data
        if len(self._buf) > MAX_BUFFER_BYTES:
            self.counters.garbage_bytes += len(self._buf)
            self._buf.clear()

    def next_frame(self) -> Frame | None:
        """Return the next complete wanted frame, or None until more bytes arrive."""
        c = self.counters
        buf = self._buf
        n = len(buf)
        i = self._pos
        try:
            while i < n:
                stx = buf[i]
                if stx != STX_V2 and stx != STX_V1:
                    # Resync: jump to the next start marker.
                    j2 = buf.find(STX_V2, i)
                    j1 = buf.find(STX_V1, i)
                    j = min(x for x in (j2, j1, n) if x >= 0)
                    c.garbage_bytes += j - i
                    i = j
                    continue
                if stx == STX_V2:
                    if n - i < HEADER_LEN_V2:
                        return None
                    incompat = buf[i + 2]
                    if incompat & ~IFLAG_SIGNED:
                        # Unknown incompatibility flag: we must not parse it; resync past STX.
                        c.garbage_bytes += 1
                        i += 1
                        continue
                    signed = bool(incompat & IFLAG_SIGNED)
                    total = HEADER_LEN_V2 + buf[i + 1] + CRC_LEN + (SIGNATURE_LEN if signed else 0)
                    if n - i < total:
                        return None
                    sysid = buf[i + 5]
                    compid = buf[i + 6]
                    msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                else:
                    if n - i < HEADER_LEN_V1:
                        return None
                    signed = False
                    total = HEADER_LEN_V1 + buf[i + 1] + CRC_LEN
                    if n - i < total:
                        return None
                    sysid = buf[i + 3]
                    compid = buf[i + 4]
                    msgid = buf[i + 5]
                c.frames += 1
                start = i
                i += total
                if msgid not in self.wanted:
                    if msgid in KNOWN_IDS:
                        c.dropped_unwanted += 1
                    else:
                        c.unknown_id += 1
                    continue
                return Frame(msgid, sysid, compid, signed, bytes(buf[start:i]), start)
            return None
        finally:
            self._pos = i

    def reject(self, frame: Frame) -> None:
        """A wanted frame failed its CRC: rescan from its second byte (it may be garbage)."""
        self._pos = frame.offset + 1

def _payload_end(fr: Frame) -> int:
    """Where a whole frame's payload ends (its CRC starts)."""
    return len(fr.data) - CRC_LEN - (SIGNATURE_LEN if fr.signed else 0)


def frame_crc_ok(fr: Frame, crc_extra: int) -> bool:
    """True if a whole frame's checksum (header and payload, plus its CRC extra) is right."""
    d = fr.data
    end = _payload_end(fr)
    return crc_x25(d[1:end] + bytes((crc_extra,))) == d[end] | (d[end + 1] << 8)


def _position_fields(fr: Frame) -> tuple[int, ...] | None:
    """GLOBAL_POSITION_INT's fields from a whole frame (v1 or v2), or None on a bad CRC.

    As pymavlink's decode: the CRC covers header and payload plus the CRC extra; a payload
    cut short by MAVLink 2's trailing-zero truncation is zero-padded, a longer one is cut.
    """
    if not frame_crc_ok(fr, GPI_CRC_EXTRA):
        return None
    d = fr.data
    head = HEADER_LEN_V2 if d[0] == STX_V2 else HEADER_LEN_V1
    payload = d[head:_payload_end(fr)]
    if len(payload) < GPI_PAYLOAD.size:
        payload += bytes(GPI_PAYLOAD.size - len(payload))
    return GPI_PAYLOAD.unpack_from(payload)


# --- Signing ----------------------------------------------------------------------------------

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
SIGNING_TICKS_PER_S = 100_000  # 10 µs units


_MCRF4XX = getattr(mavlink, "mcrf4xx", None)  # fastcrc's, when pymavlink found it


def crc_x25(data: bytes) -> int:
    """CRC-16/MCRF4XX of ``data``, the MAVLink checksum (compiled when fastcrc is there)."""
    if _MCRF4XX is not None:
        return int(_MCRF4XX(data, 0xFFFF))
    return int(mavlink.x25crc(data).crc)


@cache
def _crc_tables(n: int, crc_extra: int) -> tuple[NDArray[np.uint16], int]:
    """CRC of ``n`` bytes + ``crc_extra`` as a table: crc = c ^ XOR_i T[i, byte_i].

    The CRC is affine over GF(2) in the message bits for a fixed length, so each byte's
    contribution is independent of the others; the table is built from 8 n single-bit
    messages, and one fancy index plus one XOR-reduce then checks a whole batch of frames.
    """
    tail = bytes((crc_extra,))
    c = crc_x25(bytes(n) + tail)
    bit = np.zeros((n, 8), dtype=np.uint16)
    for i in range(n):
        for b in range(8):
            msg = bytearray(n)
            msg[i] = 1 << b
            bit[i, b] = crc_x25(bytes(msg) + tail) ^ c
    has = ((np.arange(256)[:, None] >> np.arange(8)) & 1).astype(bool)  # (256, 8)
    table = np.bitwise_xor.reduce(np.where(has[None, :, :], bit[:, None, :], 0), axis=2)
    return table.astype(np.uint16), c


def crc_x25_rows(rows: NDArray[np.uint8], crc_extra: int) -> NDArray[np.uint16]:
    """MAVLink checksum of each row of ``rows`` (k, n) followed by ``crc_extra``."""
    table, c = _crc_tables(rows.shape[1], crc_extra)
    contrib = table[np.arange(rows.shape[1]), rows]
    crc: NDArray[np.uint16] = np.bitwise_xor.reduce(contrib, axis=1) ^ np.uint16(c)
    return crc


def signing_timestamp(unix_s: float) -> int:
    """MAVLink 2 signing timestamp (10 µs since 2015-01-01) for a Unix time."""
    return int((unix_s - SIGNING_EPOCH_UNIX_S) * SIGNING_TICKS_PER_S)


@dataclass(frozen=True)
class Signing:
    """Per-link signing: a 32-byte key; ``required`` rejects unsigned incoming frames."""

    key: bytes
    required: bool
    link_id: int = 0

    def __repr__(self) -> str:  # the key is never logged
        return f"Signing(required={self.required}, link_id={self.link_id})"


def _signing_refusal(fr: Frame, key: bytes, required: bool) -> str:
    """Why a frame fails signing before pymavlink sees it ('' if it may go on).

    pymavlink records a stream's timestamp before it checks the signature, so one forged
    frame with a far-future timestamp would make it refuse every genuine frame after it;
    the signature is therefore checked here first.
    """
    if not fr.signed:
        return "unsigned" if required else ""
    return "" if signature_valid(fr.data, key) else "wrong_key"


def signature_valid(frame: bytes, key: bytes) -> bool:
    """True if a whole signed MAVLink 2 frame carries the signature ``key`` makes for it."""
    return hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


# --- One peer ---------------------------------------------------------------------------------


class MavlinkPeer:
    """One MAVLink peer (a link, or one UDP address): parser state, sequence numbers, encoders."""

    def __init__(
        self,
        src_system: int = DAEMON_SYSTEM_ID,
        src_component: int = MAV_COMP_ID_ONBOARD_COMPUTER,
        *,
        wanted: frozenset[int] = WANTED_IDS,
        signing: Signing | None = None,
        now_unix_s: float = 0.0,
        counters: LinkCounters | None = None,
    ) -> None:
        self.counters = counters or LinkCounters()
        self.splitter = FrameSplitter(wanted, self.counters)
        self.mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self.signing = signing
        if signing is not None:
            s = self.mav.signing
            s.secret_key = signing.key
            s.sign_outgoing = True
            s.link_id = signing.link_id
            s.timestamp = signing_timestamp(now_unix_s)
            # Not required: unsigned frames are accepted (signed ones are still verified).
            s.allow_unsigned_callback = None if signing.required else (lambda _m, _i: True)

    # Incoming

    def receive(self, data: bytes) -> list[Event]:
        """Feed received bytes; return the events decoded from them (rejections are counted)."""
        events: list[Event] = []
        c = self.counters
        sp = self.splitter
        sp.feed(data)
        key = self.signing.key if self.signing is not None else None
        required = self.signing is not None and self.signing.required
        while (fr := sp.next_frame()) is not None:
            c.wanted += 1
            if key is None and fr.msgid == MSG_GLOBAL_POSITION_INT:
                # Ten a second per vehicle: decoded here, as pymavlink would, in a third of
                # the time (no message object); on a signing link pymavlink checks it.
                fields = _position_fields(fr)
                if fields is None:
                    c.bad_crc += 1
                    sp.reject(fr)
                    continue
                try:
                    events.append(position_event(fr.sysid, fr.compid, *fields))
                except RejectedError as r:
                    c.rejected[r.reason] += 1
                    continue
                c.decoded += 1
                continue
            if key is not None and fr.data[0] == STX_V2:
                why = _signing_refusal(fr, key, required)
                if why:
                    c.bad_signature += 1
                    c.signing[why] += 1
                    continue
            try:
                msg = self.mav.decode(bytearray(fr.data))
            except mavlink.MAVError as exc:
                if "signature" in str(getattr(exc, "message", exc)):
                    c.bad_signature += 1  # authentic key, old timestamp: a replay
                    c.signing["replayed"] += 1
                else:
                    c.bad_crc += 1
                    sp.reject(fr)
                continue
            try:
                ev = convert(msg)
            except RejectedError as r:
                c.rejected[r.reason] += 1
                continue
            if ev is not None:
                c.decoded += 1
                events.append(ev)
        return events

    def set_time(self, unix_s: float) -> None:
        """Keep the outgoing signing timestamp at least the wall clock (time passed in)."""
        if self.signing is not None:
            s = self.mav.signing
            s.timestamp = max(s.timestamp, signing_timestamp(unix_s))

    # Outgoing

    def _pack(self, msg: Any) -> bytes:
        data: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256  # pack() does not advance the sequence
        self.counters.frames_out += 1
        return data

    def _frame(self, msgid: int, crc_extra: int, payload: bytes) -> bytes:
        """A MAVLink 2 frame of ``payload``, byte for byte what pymavlink's pack() makes.

        The hot path (a setpoint per vehicle per tick): pymavlink builds a message object,
        a header object and several buffers per frame; this is one header, CRC and signature.
        """
        mav = self.mav
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:  # MAVLink 2 drops trailing zero bytes
            n -= 1
        if n != len(payload):
            payload = payload[:n]
        sign = mav.signing.sign_outgoing
        head = HEADER_V2.pack(STX_V2, n, IFLAG_SIGNED if sign else 0, 0, mav.seq,
                              mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16)
        body = head + payload
        frame = body + CRC.pack(crc_x25(body[1:] + bytes((crc_extra,))))
        if sign:
            sg = mav.signing
            frame += SIGN_LINK_TS.pack(sg.link_id, sg.timestamp)[:7]
            frame += hashlib.sha256(sg.secret_key + frame).digest()[:6]
            sg.timestamp += 1
        mav.seq = (mav.seq + 1) % 256
        self.counters.frames_out += 1
        return frame

    def heartbeat(self) -> bytes:
        """Our HEARTBEAT: onboard controller, no autopilot, active."""
        return self._pack(
            self.mav.heartbeat_encode(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE
            )
        )

    def mission_request_list(self, target_system: int, target_component: int,
                             mission_type: int) -> bytes:
        """MISSION_REQUEST_LIST (#43): start a download of ``mission_type``."""
        return self._pack(self.mav.mission_request_list_encode(
            target_system, target_component, mission_type))

    def mission_request_int(self, target_system: int, target_component: int, seq: int,
                            mission_type: int) -> bytes:
        """MISSION_REQUEST_INT (#51): ask for item ``seq``."""
        return self._pack(self.mav.mission_request_int_encode(
            target_system, target_component, seq, mission_type))

    def mission_ack(self, target_system: int, target_component: int, result: int,
                    mission_type: int) -> bytes:
        """MISSION_ACK (#47): end a download (0 accepted) or refuse a transfer."""
        return self._pack(self.mav.mission_ack_encode(
            target_system, target_component, result, mission_type))

    def velocity_setpoint(
        self,
        target_system: int,
        target_component: int,
        time_boot_ms: int,
        vel_ned_mps: tuple[float, ...],
        yaw_rad: float | None = None,
    ) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, velocity only (3527) or + yaw (2503)."""
        mask = TYPE_MASK_VELOCITY if yaw_rad is None else TYPE_MASK_VELOCITY_YAW
        vn, ve, vd = vel_ned_mps
        payload = SETPOINT_PAYLOAD.pack(
            time_boot_ms & 0xFFFFFFFF, 0.0, 0.0, 0.0, vn, ve, vd, 0.0, 0.0, 0.0,
            0.0 if yaw_rad is None else yaw_rad, 0.0, mask, target_system, target_component,
            MAV_FRAME_LOCAL_NED)
        return self._frame(MSG_SET_POSITION_TARGET_LOCAL_NED, SETPOINT_CRC_EXTRA, payload)

    def velocity_setpoints(
        self,
        target_system: NDArray[np.int64],
        target_component: NDArray[np.int64],
        time_boot_ms: int,
        vel_ned_mps: NDArray[np.float64],
        yaw_rad: NDArray[np.float64],
    ) -> bytes:
        """``velocity_setpoint`` for each row (yaw NaN: velocity only), frames back to back.

        Byte for byte what one call per row would give, sequence numbers included; unsigned
        batches are packed as one numpy record array and checked with a CRC table.
        """
        k = int(target_system.shape[0])
        if k < BATCH_MIN_FRAMES or self.mav.signing.sign_outgoing:
            no_yaw = np.isnan(yaw_rad).tolist()
            return b"".join(
                self.velocity_setpoint(ts, tc, time_boot_ms, tuple(v), None if ny else y)
                for ts, tc, v, y, ny in zip(target_system.tolist(), target_component.tolist(),
                                            vel_ned_mps.tolist(), yaw_rad.tolist(), no_yaw,
                                            strict=True))
        mav = self.mav
        r = np.zeros(k, dtype=_SETPOINT_RECORD)
        r["stx"] = STX_V2
        r["len"] = SETPOINT_PAYLOAD.size
        r["seq"] = (mav.seq + np.arange(k)) % 256
        r["sysid"] = mav.srcSystem
        r["compid"] = mav.srcComponent
        r["msgid"] = MSG_SET_POSITION_TARGET_LOCAL_NED
        r["time_boot_ms"] = time_boot_ms & 0xFFFFFFFF
        r["vel"] = vel_ned_mps
        no_yaw = np.isnan(yaw_rad)
        r["yaw"] = np.where(no_yaw, 0.0, yaw_rad)
        r["type_mask"] = np.where(no_yaw, TYPE_MASK_VELOCITY, TYPE_MASK_VELOCITY_YAW)
        r["target_system"] = target_system
        r["target_component"] = target_component
        r["coordinate_frame"] = MAV_FRAME_LOCAL_NED
        rows = r.view(np.uint8).reshape(k, SETPOINT_FRAME_BYTES)
        r["crc"] = crc_x25_rows(rows[:, 1:-CRC_LEN], SETPOINT_CRC_EXTRA)
        mav.seq = (mav.seq + k) % 256
        self.counters.frames_out += k
        return r.tobytes()

    def command_long(
        self,
        target_system: int,
        target_component: int,
        command: int,
        params: Iterable[float] = (),
        confirmation: int = 0,
    ) -> bytes:
        """COMMAND_LONG with up to seven params (missing ones are 0)."""
        p = [*list(params), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        return self._pack(
            self.mav.command_long_encode(
                target_system, target_component, command, min(confirmation, 255), *p
            )
        )
