"""Pure tier: the sans-IO MAVLink core fed literal bytes, whole and byte by byte."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from companion.mavlink import (
    CommandAck,
    GlobalPosition,
    Heartbeat,
    MavlinkPeer,
    StatusText,
)

# Literal frames (made once with pymavlink 2.4.50, checked in as hex so the test does not
# depend on the encoder it is testing against).
# sys 3, ArduCopter, GUIDED, armed
HB_V2_GUIDED_ARMED = bytes.fromhex("fd09000000030100000004000000020381040357c6")
GPI_V2 = bytes.fromhex(
    "fd1c0000000301210000e80300004c52401c44f4170520a10700204e0000640038ff32002823896e"
)
HB_V1_PX4_OFFBOARD = bytes.fromhex("fe090007010000000600020c810403a64f")  # sys 7
GPI_NO_FIX = bytes.fromhex(
    "fd1c00000007012100000500000000000000000000000000000000000000000000000000ffff5906"
)
GPI_BAD_LAT = bytes.fromhex(
    "fd1c00000007012100000500000080d99f38000000000000000000000000000000000000ffffee64"
)
ACK_511 = bytes.fromhex("fd0a00000007014d0000ff01000000000000fabf9f7c")
STATUSTEXT = bytes.fromhex(
    "fd1f0000000701fd00000450726541726d3a204e65656420506f736974696f6e20457374696d617465bb2d"
)
UNKNOWN_ID = bytes.fromhex("fd00000000070140c30f0000")  # msgid 0x0fc340: not in the dialect


def attitude_frame() -> bytes:
    """A known but unwanted message (ATTITUDE, #30)."""
    v = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    data: bytes = v.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(v)
    return data


STREAM = b"\x00\x01garbage" + HB_V2_GUIDED_ARMED + attitude_frame() + GPI_V2 + HB_V1_PX4_OFFBOARD


def expected_stream() -> list[mc.Event]:
    return [
        Heartbeat(3, 1, 3, 2, 129, 4, 4, True, "GUIDED"),
        GlobalPosition(3, 1, 1000, 47.397742, 8.545594, 500.0, 20.0, (1.0, -2.0, 0.5), math.pi / 2),
        Heartbeat(7, 1, 12, 2, 129, 6 << 16, 4, True, "OFFBOARD"),
    ]


def test_whole_stream_decodes_to_events() -> None:
    p = MavlinkPeer()
    assert p.receive(STREAM) == expected_stream()
    c = p.counters
    assert (c.frames, c.decoded, c.dropped_unwanted, c.garbage_bytes) == (4, 3, 1, 9)
    assert c.bad_crc == 0


def test_byte_by_byte_gives_the_same_events() -> None:
    p = MavlinkPeer()
    events: list[mc.Event] = []
    for b in STREAM:
        events += p.receive(bytes([b]))
    assert events == expected_stream()


@pytest.mark.parametrize("chunk", [2, 3, 5, 7, 11, 64])
def test_any_chunking_gives_the_same_events(chunk: int) -> None:
    p = MavlinkPeer()
    events: list[mc.Event] = []
    for i in range(0, len(STREAM), chunk):
        events += p.receive(STREAM[i : i + chunk])
    assert events == expected_stream()


def test_unwanted_messages_are_not_decoded(monkeypatch: pytest.MonkeyPatch) -> None:
    p = MavlinkPeer()
    seen: list[int] = []
    real = p.mav.decode

    def spy(buf: bytearray) -> Any:
        seen.append(buf[7] if buf[0] == mc.STX_V2 else buf[5])
        return real(buf)

    monkeypatch.setattr(p.mav, "decode", spy)
    p.receive(attitude_frame() * 5 + HB_V2_GUIDED_ARMED)
    assert seen == [0]
    assert p.counters.dropped_unwanted == 5


def test_bad_crc_is_counted_and_the_next_frame_survives() -> None:
    bad = bytearray(GPI_V2)
    bad[-1] ^= 0xFF
    p = MavlinkPeer()
    assert p.receive(bytes(bad) + HB_V2_GUIDED_ARMED) == [expected_stream()[0]]
    assert p.counters.bad_crc == 1


def test_truncated_frame_swallowing_a_real_one_resyncs() -> None:
    # A lone STX and a header claiming a long wanted payload, then a real frame inside it.
    fake = bytes([0xFD, 40, 0, 0, 0, 3, 1, 33, 0, 0])
    p = MavlinkPeer()
    events = p.receive(fake + HB_V2_GUIDED_ARMED + GPI_V2 + HB_V2_GUIDED_ARMED)
    assert expected_stream()[0] in events
    assert p.counters.bad_crc >= 1


def test_unknown_id_is_counted_not_fatal() -> None:
    p = MavlinkPeer()
    assert p.receive(UNKNOWN_ID + HB_V2_GUIDED_ARMED) == [expected_stream()[0]]
    assert p.counters.unknown_id == 1


def test_a_stray_start_marker_does_not_swallow_the_next_datagram() -> None:
    # Random bytes ending in a start marker and a header of an unknown id claiming 200 bytes.
    stray = b"\x17\x99" + bytes([0xFD, 200, 0, 0, 0, 3, 1, 0x40, 0xC3, 0x0F])
    hb = expected_stream()[0]
    p = MavlinkPeer()  # the next datagram opens with a whole frame: the stray one is over
    assert p.receive(stray, datagram=True) == []
    assert p.receive(HB_V2_GUIDED_ARMED, datagram=True) == [hb]
    assert p.counters.garbage_bytes == 12
    p = MavlinkPeer()  # ... and when it does not, the stray frame is refused at its checksum
    assert p.receive(stray, datagram=True) == []
    assert p.receive(b"\x00" + HB_V2_GUIDED_ARMED, datagram=True) == []  # 22 of 212 bytes
    assert p.receive(bytes(190) + HB_V2_GUIDED_ARMED, datagram=True) == [hb, hb]
    p = MavlinkPeer()  # a byte stream waits for the stray frame's 200 bytes and loses the beat
    assert p.receive(stray) == [] and p.receive(HB_V2_GUIDED_ARMED) == []


@pytest.mark.parametrize("cut", [1, 7, 10, 15, 20])
def test_a_frame_split_over_datagrams_is_one_frame(cut: int) -> None:
    # A serial-to-UDP bridge cuts the byte stream anywhere.
    for datagram in (True, False):
        p = MavlinkPeer()
        assert p.receive(GPI_V2 + HB_V2_GUIDED_ARMED[:cut], datagram=datagram) \
            == [expected_stream()[1]]
        assert p.receive(HB_V2_GUIDED_ARMED[cut:] + GPI_V2, datagram=datagram) \
            == [expected_stream()[0], expected_stream()[1]]
        assert p.counters.garbage_bytes == 0


def test_unknown_incompat_flag_is_skipped() -> None:
    odd = bytearray(HB_V2_GUIDED_ARMED)
    odd[2] = 0x80
    p = MavlinkPeer()
    assert p.receive(bytes(odd) + HB_V2_GUIDED_ARMED) == [expected_stream()[0]]


def test_hostile_positions_are_rejected_with_a_reason() -> None:
    p = MavlinkPeer()
    assert p.receive(GPI_NO_FIX + GPI_BAD_LAT) == []
    assert p.counters.rejected == {"position_no_fix": 1, "position_latlon_range": 1}


def test_command_ack_and_statustext() -> None:
    p = MavlinkPeer()
    assert p.receive(ACK_511 + STATUSTEXT) == [
        CommandAck(7, 1, 511, 0, 250, 191),
        StatusText(7, 1, 4, "PreArm: Need Position Estimate"),
    ]


def test_buffer_is_capped_against_endless_partial_frames() -> None:
    p = MavlinkPeer()
    for _ in range(100):
        p.receive(b"\xfd\xff\x00\x00\x00\x01\x01\x21\x00\x00" + b"\x00" * 1000)
    assert len(p.splitter._buf) <= mc.MAX_BUFFER_BYTES


@pytest.mark.parametrize(
    ("autopilot", "custom", "name", "ok"),
    [
        (3, 4, "GUIDED", True),
        (3, 5, "LOITER", False),
        (3, 0, "STABILIZE", False),
        (3, 17, "BRAKE", False),
        (12, mc.px4_custom_mode(6), "OFFBOARD", True),
        (12, mc.px4_custom_mode(4, 3), "AUTO.LOITER", False),
        (12, mc.px4_custom_mode(4, 2), "AUTO.TAKEOFF", False),
        (12, mc.px4_custom_mode(4, 6), "AUTO.LAND", False),
        (12, mc.px4_custom_mode(4, 5), "AUTO.RTL", False),
    ],
)
def test_modes(autopilot: int, custom: int, name: str, ok: bool) -> None:
    assert mc.mode_name(autopilot, custom) == name
    assert mc.accepts_setpoints(autopilot, custom) is ok


# --- Outgoing, checked field by field as the autopilots read them --------------------------


def decode_one(data: bytes) -> Any:
    rx = mavlink.MAVLink(None)
    msgs = rx.parse_buffer(data)
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


def test_velocity_setpoint_fields() -> None:
    p = MavlinkPeer()
    m = decode_one(p.velocity_setpoint(3, 1, 123456, (1.5, -2.0, 0.5)))
    assert m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (m.get_srcSystem(), m.get_srcComponent()) == (250, 191)
    assert (m.target_system, m.target_component) == (3, 1)
    assert m.coordinate_frame == 1
    assert m.type_mask == 3527 == 0b110111000111
    assert m.time_boot_ms == 123456
    assert (m.vx, m.vy, m.vz) == (1.5, -2.0, 0.5)
    assert (m.x, m.y, m.z, m.yaw, m.yaw_rate) == (0, 0, 0, 0, 0)


def test_velocity_yaw_setpoint_mask() -> None:
    p = MavlinkPeer()
    m = decode_one(p.velocity_setpoint(3, 1, 0, (1.0, 0.0, 0.0), yaw_rad=0.25))
    assert m.type_mask == 2503 == 0x09C7
    assert m.yaw == pytest.approx(0.25)


def test_heartbeat_identity_and_sequence() -> None:
    p = MavlinkPeer()
    a, b = decode_one(p.heartbeat()), decode_one(p.heartbeat())
    assert (a.type, a.autopilot, a.get_srcComponent()) == (18, 8, 191)
    assert b.get_seq() == (a.get_seq() + 1) % 256


def test_command_long() -> None:
    p = MavlinkPeer()
    m = decode_one(p.command_long(3, 1, mc.MAV_CMD_SET_MESSAGE_INTERVAL, (33, 100000)))
    assert (m.command, m.param1, m.param2, m.param7) == (511, 33, 100000, 0)


# --- Signing -------------------------------------------------------------------------------

KEY = bytes(range(32))
NOW = 1_700_000_000.0


def signed_sender(key: bytes, now: float = NOW) -> Any:
    v = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    v.signing.secret_key = key
    v.signing.sign_outgoing = True
    v.signing.timestamp = mc.signing_timestamp(now)
    return v


def test_signing_required_accepts_good_rejects_unsigned_and_wrong_key() -> None:
    rx = MavlinkPeer(signing=mc.Signing(KEY, required=True), now_unix_s=NOW)
    good = signed_sender(KEY)
    frame = good.heartbeat_encode(2, 3, 129, 4, 4).pack(good)
    assert len(rx.receive(frame)) == 1
    assert rx.receive(HB_V2_GUIDED_ARMED) == []
    wrong = signed_sender(bytes(32))
    assert rx.receive(wrong.heartbeat_encode(2, 3, 129, 4, 4).pack(wrong)) == []
    assert rx.receive(frame) == []  # replay
    assert rx.counters.bad_signature == 3


def test_signing_not_required_still_accepts_unsigned() -> None:
    rx = MavlinkPeer(signing=mc.Signing(KEY, required=False), now_unix_s=NOW)
    assert len(rx.receive(HB_V2_GUIDED_ARMED)) == 1


def test_outgoing_is_signed_and_verifiable() -> None:
    tx = MavlinkPeer(signing=mc.Signing(KEY, required=True), now_unix_s=NOW)
    data = tx.heartbeat()
    assert data[2] & mc.IFLAG_SIGNED
    rx = MavlinkPeer(signing=mc.Signing(KEY, required=True), now_unix_s=NOW)
    (hb,) = rx.receive(data)
    assert isinstance(hb, Heartbeat) and not hb.is_autopilot
    assert rx.counters.bad_signature == 0


def test_signing_repr_hides_the_key() -> None:
    assert KEY.hex() not in repr(mc.Signing(KEY, True))
    assert str(list(KEY)) not in repr(mc.Signing(KEY, True))
