"""The receive path every personality shares: header filter, signatures, parse, dispatch.

Frames are filtered on the MAVLink 2 header before any decoding (messages the vehicle never
acts on, or for another system, cost a dict lookup); with a signing key signatures are checked
before pymavlink sees a frame; each decoded message goes to the one handler for its id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from sitl_stub.autopilot import Command, Peer, VehicleState
from sitl_stub.flight import wrap

M = mavlink

# Messages a vehicle acts on, with the offset of target_system in the payload (None: no
# target). Everything else is skipped from the header alone, before any decoding.
HANDLED_TARGET_OFFSET: dict[int, int | None] = {
    M.MAVLINK_MSG_ID_SET_MODE: 4,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: 2,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: 0,
    M.MAVLINK_MSG_ID_PARAM_SET: 4,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: 0,
    M.MAVLINK_MSG_ID_MISSION_COUNT: 2,
    M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: 0,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: 2,
    M.MAVLINK_MSG_ID_MISSION_REQUEST: 2,
    M.MAVLINK_MSG_ID_MISSION_ITEM_INT: 32,
    M.MAVLINK_MSG_ID_MISSION_ITEM: 32,
    M.MAVLINK_MSG_ID_MISSION_ACK: 0,
    M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: 2,
    M.MAVLINK_MSG_ID_COMMAND_INT: 34,
    M.MAVLINK_MSG_ID_COMMAND_LONG: 30,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: 50,
    M.MAVLINK_MSG_ID_TIMESYNC: 16,
    M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: 2,
    M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: 1,
}

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (set = ignore).
POS_BITS = 0b111
VEL_BITS = 0b111000
YAW_BIT = 1024
YAW_RATE_BIT = 2048


# MAVFTP (FILE_TRANSFER_PROTOCOL payload): opcodes and NAK errors (ArduPilot AP_MAVLinkFTP, PX4 MavlinkFTP).
FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS = 1, 2
FTP_ACK, FTP_NAK = 128, 129
FTP_ERR_FAIL_ERRNO = 2
ENOENT = 2



@dataclass
class Counters:
    """What happened to incoming traffic (tests and diagnostics)."""

    received: int = 0
    skipped: int = 0  # not for us, or a message we never act on
    bad_signature: int = 0
    unsigned_rejected: int = 0
    bad_data: int = 0
    setpoints: int = 0
    setpoints_dropped: int = 0


class Receiver:
    """Turns one vehicle's incoming bytes into calls on it."""

    def __init__(self, v: VehicleState) -> None:
        self.v = v
        self.counters = Counters()

    def process(self, peer: Peer, data: bytes, now_s: float) -> None:
        """Handle the bytes ``peer`` sent (whole datagrams or stream chunks)."""
        if peer.splitter is not None:
            data = self._verified(peer.splitter, data)
            if not data:
                return
        mav = peer.mav
        if mav.buf_len() == 0 and data[:1] == b"\xfd":
            data = self._prefilter(data)
            if not data:
                return
        for msg in mav.parse_buffer(data) or ():
            self._handle(msg, now_s, peer)

    def _verified(self, sp: mc.FrameSplitter, data: bytes) -> bytes:
        """Whole frames whose signature is ours (or unsigned, for pymavlink to refuse).

        pymavlink records a stream's timestamp before it checks the signature: one forged
        frame with a far-future timestamp would make it refuse the genuine sender for good.
        """
        key = self.v.signing_key
        assert key is not None
        sp.feed(data)
        keep: list[bytes] = []
        c = self.counters
        while (fr := sp.next_frame()) is not None:
            if not mc.frame_crc_ok(fr, mavlink.mavlink_map[fr.msgid].crc_extra):
                c.bad_data += 1
                sp.reject(fr)  # it may be garbage that looked like a header: rescan
                continue
            if fr.signed and not mc.signature_valid(fr.data, key):
                c.bad_signature += 1
                continue
            keep.append(fr.data)
        c.bad_data += sp.counters.garbage_bytes  # bytes between frames
        sp.counters.garbage_bytes = 0
        return b"".join(keep)

    def _prefilter(self, data: bytes) -> bytes:
        """Keep only whole MAVLink 2 frames we act on that are addressed to us (header peek)."""
        keep: list[bytes] = []
        n = len(data)
        pos = 0
        own = self.v.system_id
        while pos < n:
            if data[pos] != 0xFD or pos + 10 > n:
                keep.append(data[pos:])  # not a clean v2 frame: let the parser judge it
                break
            plen = data[pos + 1]
            end = pos + 12 + plen + (13 if data[pos + 2] & 1 else 0)
            if end > n:  # truncated: the header lies about the length; the parser judges it
                keep.append(data[pos:])
                break
            msgid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
            off = HANDLED_TARGET_OFFSET.get(msgid, -1)
            if off == -1:
                self.counters.skipped += 1
            else:
                tgt = data[pos + 10 + off] if off is not None and off < plen else 0
                if tgt in (0, own):
                    keep.append(data[pos:end])
                else:
                    self.counters.skipped += 1
            pos = end
        return b"".join(keep)

    def _handle(self, msg: Any, now_s: float, peer: Peer) -> None:
        v, c = self.v, self.counters
        mid = msg.get_msgId()
        if mid < 0:  # BAD_DATA (robust parsing): bad CRC, bad or missing signature
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                raw = bytes(getattr(msg, "data", b""))
                if len(raw) > 2 and raw[0] == 0xFD and raw[2] & 1:
                    c.bad_signature += 1
                else:
                    c.unsigned_rejected += 1
            else:
                c.bad_data += 1
            return
        c.received += 1
        if getattr(msg, "target_system", 0) not in (0, v.system_id):
            c.skipped += 1
            return
        if getattr(msg, "target_component", 0) not in (0, 1) \
                and mid != M.MAVLINK_MSG_ID_TIMESYNC:
            c.skipped += 1
            return
        if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            self._on_setpoint(msg, now_s)
        elif mid == M.MAVLINK_MSG_ID_COMMAND_LONG:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                 msg.param7)
            v.on_command(Command(msg.command, p, None, msg), now_s, peer)
        elif mid == M.MAVLINK_MSG_ID_COMMAND_INT:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7,
                 msg.z)
            v.on_command(Command(msg.command, p, msg.frame, msg), now_s, peer)
        elif mid == M.MAVLINK_MSG_ID_SET_MODE:
            result = v.request_mode_word(msg.custom_mode, now_s)
            v.ack(peer, msg, M.MAVLINK_MSG_ID_SET_MODE, result)
        elif mid in (M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, M.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                     M.MAVLINK_MSG_ID_PARAM_SET):
            self._on_param(msg, peer)
        elif v.missions.handle(msg, peer, now_s):
            pass
        elif mid == M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            ftp_answer(v, peer, msg)
        elif mid == M.MAVLINK_MSG_ID_TIMESYNC and msg.tc1 == 0:
            # This pymavlink's TIMESYNC has no target fields: (tc1, ts1) only.
            v.send(peer, peer.mav.timesync_encode(int((now_s - v.boot_s) * 1e9), msg.ts1))
        elif not v.ap.message(v, peer, msg, now_s):
            c.skipped += 1

    def _on_param(self, msg: Any, peer: Peer) -> None:
        v = self.v
        names = list(v.params)
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for idx, name in enumerate(names):
                self._send_param(peer, name, idx, len(names))
            return
        pid = _param_id(msg.param_id)
        if mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if 0 <= msg.param_index < len(names):
                pid = names[msg.param_index]
        elif pid in v.params and math.isfinite(msg.param_value):
            v.params[pid] = float(msg.param_value)
        else:
            return
        if pid in v.params:
            self._send_param(peer, pid, names.index(pid), len(names))

    def _send_param(self, peer: Peer, name: str, index: int, count: int) -> None:
        self.v.send(peer, peer.mav.param_value_encode(
            name.encode(), self.v.params[name], M.MAV_PARAM_TYPE_REAL32, count, index))

    def _on_setpoint(self, msg: Any, now_s: float) -> None:
        v, c = self.v, self.counters
        c.setpoints += 1
        mask = msg.type_mask
        has_pos = not mask & POS_BITS
        has_vel = not mask & VEL_BITS
        used = (msg.x, msg.y, msg.z) if has_pos else (msg.vx, msg.vy, msg.vz)
        if msg.coordinate_frame not in v.ap.setpoint_frames or not (has_pos or has_vel) \
                or not all(math.isfinite(x) for x in (*used, msg.yaw, msg.yaw_rate)):
            # NaN or inf would poison the shared physics state of every vehicle.
            c.setpoints_dropped += 1
            return
        # PX4 judges the stream whatever the mode: OFFBOARD needs it running first.
        if now_s - v.last_setpoint_s > v.ap.setpoint_gap_s:
            v.stream_start_s = now_s
        v.last_setpoint_s = now_s
        if not v.ap.accepts_setpoints(v):
            c.setpoints_dropped += 1
            return
        f = v.flight
        frame = msg.coordinate_frame
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        cy, sy = math.cos(f.yaw), math.sin(f.yaw)

        def rot(x: float, y: float) -> tuple[float, float]:  # body/NED (x fwd, y right) -> N, E
            return (cy * x - sy * y, sy * x + cy * y) if body else (x, y)

        # Yaw: an absolute heading, a rate, or (both ignored) the autopilot's own choice.
        f.yaw_target = None if mask & YAW_BIT else float(msg.yaw)
        f.yaw_rate = 0.0 if mask & YAW_RATE_BIT else float(msg.yaw_rate)
        f.auto_yaw = bool(mask & YAW_BIT and mask & YAW_RATE_BIT)
        if f.yaw_target is not None and body:
            f.yaw_target = wrap(f.yaw + f.yaw_target)
        if has_pos:
            n, e = rot(msg.x, msg.y)
            # LOCAL_NED is relative to the EKF origin; the OFFSET and BODY frames to here.
            origin = v.ekf_origin_enu
            local = frame == M.MAV_FRAME_LOCAL_NED and origin is not None
            base = origin if local and origin is not None else f.pos
            f.go_to((float(base[0]) + e, float(base[1]) + n, float(base[2]) - msg.z))
        else:
            vn, ve = rot(msg.vx, msg.vy)
            f.fly_velocity(ve, vn, -msg.vz)


def ftp_answer(v: VehicleState, peer: Peer, msg: Any) -> None:
    """MAVFTP as an autopilot without files: sessions reset, every open NAKs ENOENT.

    Clients (MAVProxy's parameter download) then fall back to PARAM_REQUEST_LIST at once
    instead of waiting for their FTP timeout.
    """
    req = bytes(msg.payload)
    if len(req) < 12:
        return
    seq = (int.from_bytes(req[0:2], "little") + 1) & 0xFFFF
    session, opcode = req[2], req[3]
    if opcode in (FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS):
        body = bytes((FTP_ACK, 0, opcode, 0, 0)) + bytes(4)
    else:
        body = bytes((FTP_NAK, 2, opcode, 0, 0)) + bytes(4) + bytes((FTP_ERR_FAIL_ERRNO, ENOENT))
    payload = (seq.to_bytes(2, "little") + bytes((session,)) + body).ljust(251, b"\0")
    v.send(peer, peer.mav.file_transfer_protocol_encode(
        0, msg.get_srcSystem(), msg.get_srcComponent(), payload))


def _param_id(raw: object) -> str:
    s = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return s.split("\0", 1)[0]
