"""Cheap MAVLink 2 framing for the telemetry streams: payload bytes in, whole frames out.

PX4's onboard link streams ~400 messages/s per vehicle; pymavlink's encoder costs ~4 µs a
message, a struct pack plus one compiled CRC call ~0.6 µs. ``FrameEncoder`` frames a payload
on a peer's pymavlink codec (it shares its sequence numbers and signing state, so acks and
parameters sent through pymavlink interleave correctly). ``Template`` is a filler message:
a payload computed once from representative values, only its time field patched per send.
"""

from __future__ import annotations

import functools
import hashlib
import struct
from collections.abc import Callable
from typing import Any

import fastcrc
from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink
_mcrf4xx: Callable[[bytes, int], int] = fastcrc.crc16.mcrf4xx
_SIGN_HEADER = struct.Struct("<BQ")
MAVLINK2_MAGIC = 0xFD
INCOMPAT_SIGNED = 0x01
SIGNATURE_LEN = 13

# Payload layouts (wire order: fields sorted by size, as the MAVLink generator orders them).
ATTITUDE = struct.Struct("<I6f")  # time_boot_ms, roll, pitch, yaw, rollspeed, pitchspeed, yawspeed
LOCAL_POSITION_NED = struct.Struct("<I6f")  # time_boot_ms, x, y, z, vx, vy, vz
GLOBAL_POSITION_INT = struct.Struct("<Iiiiihhh H".replace(" ", ""))
# time_boot_ms, q[4], rollspeed, pitchspeed, yawspeed (+ repr_offset_q[4] extension, zero)
ATTITUDE_QUATERNION = struct.Struct("<I7f")
_TIME_MS = struct.Struct("<I")
_TIME_US = struct.Struct("<Q")


def _crc_extra(msgid: int) -> bytes:
    return bytes((int(mavlink.mavlink_map[msgid].crc_extra),))


class FrameEncoder:
    """Frames payloads as MAVLink 2 messages from (system, component) on one peer's codec."""

    def __init__(self, mav: mavlink.MAVLink, system_id: int, component_id: int,
                 truncate: bool = True) -> None:
        self.mav = mav
        self.truncate = truncate
        self.src = bytes((system_id & 0xFF, component_id & 0xFF))
        self._extra: dict[int, bytes] = {}

    def frame(self, msgid: int, payload: bytes) -> bytes:
        """One frame for ``payload`` (trailing zeros truncated unless told not to)."""
        body = (payload.rstrip(b"\0") or payload[:1]) if self.truncate else payload
        mav = self.mav
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        sign = mav.signing.sign_outgoing and mav.signing.secret_key is not None
        hdr = bytes((MAVLINK2_MAGIC, len(body), INCOMPAT_SIGNED if sign else 0, 0, seq)) \
            + self.src + msgid.to_bytes(3, "little")
        extra = self._extra.get(msgid)
        if extra is None:
            extra = self._extra[msgid] = _crc_extra(msgid)
        crc = _mcrf4xx(hdr[1:] + body + extra, 0xFFFF)
        out = hdr + body + crc.to_bytes(2, "little")
        if sign:
            tail = _SIGN_HEADER.pack(mav.signing.link_id, mav.signing.timestamp)[:7]
            key: bytes = mav.signing.secret_key
            out += tail + hashlib.sha256(key + out + tail).digest()[:6]
            mav.signing.timestamp += 1
        return out


class Template:
    """A filler message: fixed payload bytes, the leading time field patched on each send."""

    def __init__(self, msg: Any) -> None:
        cls = type(msg)
        self.msgid: int = int(cls.id)
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        raw: bytes = msg.pack(mav)
        plen = raw[1]
        # Pad back the zeros pymavlink truncated so the time field can be patched in place.
        self.payload = raw[10 : 10 + plen].ljust(struct.calcsize(cls.unpacker.format), b"\0")
        first = cls.ordered_fieldnames[0]
        wide = cls.fieldtypes[cls.fieldnames.index(first)] == "uint64_t"
        # Scale to the field's unit; SERVO_OUTPUT_RAW's time_usec is a 32-bit field.
        self.scale = 1000.0 if first == "time_boot_ms" else 1e6 if first == "time_usec" else 0.0
        self.time: struct.Struct = _TIME_US if wide else _TIME_MS
        self.mask = (1 << 64) - 1 if wide else 0xFFFFFFFF

    def build(self, time_boot_s: float) -> bytes:
        """The payload with its time field at ``time_boot_s`` since boot."""
        if not self.scale:
            return self.payload
        t = self.time
        return t.pack(int(max(0.0, time_boot_s) * self.scale) & self.mask) + self.payload[t.size:]


def templates(msgs: list[Any]) -> dict[int, Template]:
    """Filler templates keyed by message id."""
    return {int(type(m).id): Template(m) for m in msgs}


def _nan(n: int) -> list[float]:
    return [float("nan")] * n


@functools.cache
def px4_fillers() -> dict[int, Template]:
    """PX4 messages the stub has no model for, with the values a hovering SIH quad reports."""
    e = mavlink.MAVLink(None)
    nan = float("nan")
    return templates([
        e.highres_imu_encode(0, 0.01, -0.02, -9.81, 0.001, -0.001, 0.0, 0.21, 0.01, 0.42,
                             950.0, 0.0, 488.0, 25.0, 0x1FFF, 0),
        e.odometry_encode(0, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 0.0, 0.0, 0.0,
                          [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                          [1e-4, *_nan(5), 1e-4, *_nan(4), 1e-4, *_nan(3), 1e-4, *_nan(2),
                           1e-4, nan, 1e-4],
                          [1e-3, *_nan(5), 1e-3, *_nan(4), 1e-3, *_nan(3), 1e-3, *_nan(2),
                           1e-3, nan, 1e-3], 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100),
        e.altitude_encode(0, 584.0, 584.0, 0.0, 0.0, 0.0, nan),
        e.distance_sensor_encode(0, 10, 4000, 10, M.MAV_DISTANCE_SENSOR_LASER, 0,
                                 M.MAV_SENSOR_ROTATION_PITCH_270, 255, 0.0, 0.0,
                                 [0.0, 0.0, 0.0, 0.0], 100),
        e.attitude_target_encode(0, 0b00000111, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0),
        e.position_target_local_ned_encode(0, M.MAV_FRAME_LOCAL_NED, 0x0DC7, nan, nan, nan,
                                           0.0, 0.0, 0.0, nan, nan, nan, nan, nan),
        e.servo_output_raw_encode(0, 0, 1000, 1000, 1000, 1000, 0, 0, 0, 0,
                                  0, 0, 0, 0, 0, 0, 0, 0),
        e.estimator_status_encode(0, 0x3FF, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.5, 0.5),
        e.battery_status_encode(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500,
                                [4100, 4100, 4100, 65535, 65535, 65535, 65535, 65535, 65535,
                                 65535], -1, -1, -1, 90),
        e.system_time_encode(0, 0),
        e.scaled_pressure_encode(0, 950.0, 0.0, 2500, 0),
        e.vibration_encode(0, 0.01, 0.01, 0.01, 0, 0, 0),
    ])


@functools.cache
def ardupilot_fillers() -> dict[int, Template]:
    """ArduCopter stream-group messages the stub has no model for (SITL-like values)."""
    e = mavlink.MAVLink(None)
    return templates([
        e.raw_imu_encode(0, 0, 0, -1000, 0, 0, 0, 210, 10, 420, 0, 25),
        e.scaled_pressure_encode(0, 950.0, 0.0, 2500, 0),
        e.power_status_encode(5000, 0, 0),
        e.meminfo_encode(0, 65535, 65536),
        e.mission_current_encode(0, 0, 0, 0),
        e.nav_controller_output_encode(0.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0),
        e.position_target_global_int_encode(0, M.MAV_FRAME_GLOBAL_INT, 0xFFF8, 0, 0, 0.0,
                                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        e.servo_output_raw_encode(0, 0, 1000, 1000, 1000, 1000, 0, 0, 0, 0,
                                  0, 0, 0, 0, 0, 0, 0, 0),
        e.rc_channels_encode(0, 16, *([1500] * 4), *([0] * 14), 255),
        e.simstate_encode(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0),
        e.ahrs2_encode(0.0, 0.0, 0.0, 584.0, 0, 0),
        e.vfr_hud_encode(0.0, 0.0, 0, 0, 584.0, 0.0),
        e.ahrs_encode(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        e.wind_encode(0.0, 0.0, 0.0),
        e.system_time_encode(0, 0),
        e.battery_status_encode(0, M.MAV_BATTERY_FUNCTION_UNKNOWN, M.MAV_BATTERY_TYPE_UNKNOWN,
                                32767, [12600, *([65535] * 9)], 0, -1, -1, 100),
        e.ekf_status_report_encode(0x3FF, 0.01, 0.01, 0.01, 0.01, 0.0),
        e.vibration_encode(0, 0.01, 0.01, 0.01, 0, 0, 0),
    ])

