"""Sans-IO MAVLink core: bytes in, events out; commands in, bytes out. No sockets, no clock.

pymavlink is used as a codec only. A small frame splitter in front of it finds frame
boundaries, peeks at the message id in the header and drops what the daemon does not use
before pymavlink spends any time on it. Decoded messages become frozen dataclasses in SI
units here and nowhere else; hostile values are rejected with a counted reason.

This module is the peer (``MavlinkPeer``: parser state, sequence numbers, encoders); its parts
are companion.mavlink_defs (MAVLink's numbers and modes), companion.mavlink_events (messages
to our dataclasses) and companion.mavlink_frames (frame splitter, checksums, signing). Every
name of the parts is importable from here.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink_defs import (
    BATCH_MIN_FRAMES,
    COPTER_BRAKE,
    COPTER_GUIDED,
    COPTER_LAND,
    COPTER_LOITER,
    COPTER_MODES,
    COPTER_RTL,
    CRC,
    CRC_LEN,
    DAEMON_SYSTEM_ID,
    GPI_CRC_EXTRA,
    GPI_PAYLOAD,
    HEADER_LEN_V1,
    HEADER_LEN_V2,
    HEADER_V2,
    IFLAG_SIGNED,
    KNOWN_IDS,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_FRAME_LOCAL_NED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_STATE_ACTIVE,
    MAV_TYPE_ONBOARD_CONTROLLER,
    MAX_BUFFER_BYTES,
    MISSION_IDS,
    MSG_ADSB_VEHICLE,
    MSG_COMMAND_ACK,
    MSG_GLOBAL_POSITION_INT,
    MSG_HEARTBEAT,
    MSG_MISSION_ACK,
    MSG_MISSION_COUNT,
    MSG_MISSION_CURRENT,
    MSG_MISSION_ITEM_INT,
    MSG_MISSION_REQUEST,
    MSG_MISSION_REQUEST_INT,
    MSG_MISSION_REQUEST_LIST,
    MSG_SET_POSITION_TARGET_LOCAL_NED,
    MSG_STATUSTEXT,
    PX4_AUTO_LOITER,
    PX4_AUTO_SUB_MODES,
    PX4_MAIN_AUTO,
    PX4_MAIN_MODES,
    PX4_MAIN_OFFBOARD,
    SETPOINT_CRC_EXTRA,
    SETPOINT_FRAME_BYTES,
    SETPOINT_PAYLOAD,
    SETPOINT_RECORD,
    SIGN_LINK_TS,
    SIGNATURE_LEN,
    STX_V1,
    STX_V2,
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_YAW,
    WANTED_IDS,
    MavResult,
    accepts_setpoints,
    mode_name,
    px4_custom_mode,
)
from companion.mavlink_events import (
    ADSB_FLAGS_VALID_ALTITUDE,
    ADSB_FLAGS_VALID_COORDS,
    ADSB_FLAGS_VALID_HEADING,
    ADSB_FLAGS_VALID_VELOCITY,
    ADSB_MAX_HEADING_CDEG,
    ADSB_MAX_ICAO,
    MAX_ABS_ALT_M,
    MAX_ABS_SPEED_MPS,
    MAX_ABS_TRAFFIC_SPEED_MPS,
    MAX_MISSION_ITEMS,
    MISSION_TYPES,
    AdsbVehicle,
    CommandAck,
    Event,
    GlobalPosition,
    Heartbeat,
    MissionAck,
    MissionCount,
    MissionCurrent,
    MissionEvent,
    MissionItem,
    RejectedError,
    StatusText,
    adsb_event,
    convert,
    finite,
    position_event,
)
from companion.mavlink_frames import (
    SIGNING_EPOCH_UNIX_S,
    SIGNING_TICKS_PER_S,
    Frame,
    FrameSplitter,
    LinkCounters,
    Signing,
    crc_x25,
    crc_x25_rows,
    frame_crc_ok,
    position_fields,
    signature_valid,
    signing_refusal,
    signing_timestamp,
)

# Every name of the three parts stays importable from here.
__all__ = [
    "ADSB_FLAGS_VALID_ALTITUDE",
    "ADSB_FLAGS_VALID_COORDS",
    "ADSB_FLAGS_VALID_HEADING",
    "ADSB_FLAGS_VALID_VELOCITY",
    "ADSB_MAX_HEADING_CDEG",
    "ADSB_MAX_ICAO",
    "BATCH_MIN_FRAMES",
    "COPTER_BRAKE",
    "COPTER_GUIDED",
    "COPTER_LAND",
    "COPTER_LOITER",
    "COPTER_MODES",
    "COPTER_RTL",
    "CRC",
    "CRC_LEN",
    "DAEMON_SYSTEM_ID",
    "GPI_CRC_EXTRA",
    "GPI_PAYLOAD",
    "HEADER_LEN_V1",
    "HEADER_LEN_V2",
    "HEADER_V2",
    "IFLAG_SIGNED",
    "KNOWN_IDS",
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "MAV_AUTOPILOT_INVALID",
    "MAV_AUTOPILOT_PX4",
    "MAV_CMD_COMPONENT_ARM_DISARM",
    "MAV_CMD_DO_SET_MODE",
    "MAV_CMD_NAV_LAND",
    "MAV_CMD_NAV_RETURN_TO_LAUNCH",
    "MAV_CMD_NAV_TAKEOFF",
    "MAV_CMD_SET_MESSAGE_INTERVAL",
    "MAV_COMP_ID_ONBOARD_COMPUTER",
    "MAV_FRAME_LOCAL_NED",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED",
    "MAV_STATE_ACTIVE",
    "MAV_TYPE_ONBOARD_CONTROLLER",
    "MAX_ABS_ALT_M",
    "MAX_ABS_SPEED_MPS",
    "MAX_ABS_TRAFFIC_SPEED_MPS",
    "MAX_BUFFER_BYTES",
    "MAX_MISSION_ITEMS",
    "MISSION_IDS",
    "MISSION_TYPES",
    "MSG_ADSB_VEHICLE",
    "MSG_COMMAND_ACK",
    "MSG_GLOBAL_POSITION_INT",
    "MSG_HEARTBEAT",
    "MSG_MISSION_ACK",
    "MSG_MISSION_COUNT",
    "MSG_MISSION_CURRENT",
    "MSG_MISSION_ITEM_INT",
    "MSG_MISSION_REQUEST",
    "MSG_MISSION_REQUEST_INT",
    "MSG_MISSION_REQUEST_LIST",
    "MSG_SET_POSITION_TARGET_LOCAL_NED",
    "MSG_STATUSTEXT",
    "PX4_AUTO_LOITER",
    "PX4_AUTO_SUB_MODES",
    "PX4_MAIN_AUTO",
    "PX4_MAIN_MODES",
    "PX4_MAIN_OFFBOARD",
    "SETPOINT_CRC_EXTRA",
    "SETPOINT_FRAME_BYTES",
    "SETPOINT_PAYLOAD",
    "SETPOINT_RECORD",
    "SIGNATURE_LEN",
    "SIGNING_EPOCH_UNIX_S",
    "SIGNING_TICKS_PER_S",
    "SIGN_LINK_TS",
    "STX_V1",
    "STX_V2",
    "TYPE_MASK_VELOCITY",
    "TYPE_MASK_VELOCITY_YAW",
    "WANTED_IDS",
    "AdsbVehicle",
    "CommandAck",
    "Event",
    "Frame",
    "FrameSplitter",
    "GlobalPosition",
    "Heartbeat",
    "LinkCounters",
    "MavResult",
    "MavlinkPeer",
    "MissionAck",
    "MissionCount",
    "MissionCurrent",
    "MissionEvent",
    "MissionItem",
    "RejectedError",
    "Signing",
    "StatusText",
    "accepts_setpoints",
    "adsb_event",
    "convert",
    "crc_x25",
    "crc_x25_rows",
    "finite",
    "frame_crc_ok",
    "mode_name",
    "position_event",
    "position_fields",
    "px4_custom_mode",
    "signature_valid",
    "signing_refusal",
    "signing_timestamp",
]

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

    def receive(self, data: bytes, *, datagram: bool = False) -> list[Event]:
        """Feed received bytes; return the events decoded from them (rejections are counted).

        ``datagram``: ``data`` is one whole UDP datagram (FrameSplitter.feed: a frame begun in
        an earlier one must prove itself by its checksum).
        """
        events: list[Event] = []
        c = self.counters
        sp = self.splitter
        sp.feed(data, datagram=datagram)
        key = self.signing.key if self.signing is not None else None
        required = self.signing is not None and self.signing.required
        while (fr := sp.next_frame()) is not None:
            c.wanted += 1
            if key is None and fr.msgid == MSG_GLOBAL_POSITION_INT:
                # Ten a second per vehicle: decoded here, as pymavlink would, in a third of
                # the time (no message object); on a signing link pymavlink checks it.
                fields = position_fields(fr)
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
                why = signing_refusal(fr, key, required)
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
        r = np.zeros(k, dtype=SETPOINT_RECORD)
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
