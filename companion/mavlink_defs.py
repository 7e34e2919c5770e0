"""MAVLink's numbers as the daemon uses them: wire format, message ids, modes, commands.

Part of the sans-IO MAVLink core (companion.mavlink re-exports every name).
"""

from __future__ import annotations

import logging
import struct
from enum import IntEnum

import numpy as np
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
SETPOINT_RECORD = np.dtype([
    ("stx", "u1"), ("len", "u1"), ("incompat", "u1"), ("compat", "u1"), ("seq", "u1"),
    ("sysid", "u1"), ("compid", "u1"), ("msgid", "<u2"), ("msgid_hi", "u1"),
    ("time_boot_ms", "<u4"), ("pos", "<f4", 3), ("vel", "<f4", 3), ("acc", "<f4", 3),
    ("yaw", "<f4"), ("yaw_rate", "<f4"), ("type_mask", "<u2"), ("target_system", "u1"),
    ("target_component", "u1"), ("coordinate_frame", "u1"), ("crc", "<u2"),
])
assert SETPOINT_RECORD.itemsize == SETPOINT_FRAME_BYTES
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
