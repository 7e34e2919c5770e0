"""Pure tier: GLOBAL_POSITION_INT decoded by our fast path is what pymavlink + convert give."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v10 import ardupilotmega as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc

I32 = st.integers(-(2**31), 2**31 - 1)
I16 = st.integers(-(2**15), 2**15 - 1)


def reference(frame: bytes) -> tuple[str, Any]:
    """What pymavlink's decode and our convert make of one frame (no signing key)."""
    try:
        msg = mavlink.MAVLink(None).decode(bytearray(frame))
    except mavlink.MAVError:
        return ("bad_crc", None)
    try:
        return ("event", mc.convert(msg))
    except mc.RejectedError as r:
        return ("rejected", r.reason)


def ours(frame: bytes) -> tuple[str, Any]:
    p = mc.MavlinkPeer()
    events = p.receive(frame)
    c = p.counters
    if events:
        return ("event", events[0])
    if c.bad_crc:
        return ("bad_crc", None)
    (reason,) = c.rejected
    return ("rejected", reason)


@settings(max_examples=300, deadline=None)
@given(t=st.integers(0, 2**32 - 1), lat=st.one_of(st.just(0), I32, st.integers(-900_000_000, 900_000_000)),
       lon=st.one_of(st.just(0), I32), alt=I32, rel=I32, vx=I16, vy=I16, vz=I16,
       hdg=st.integers(0, 65535), v1=st.booleans(), signed=st.booleans(),
       flip=st.one_of(st.none(), st.integers(1, 200)))
def test_fast_position_decode_matches_pymavlink(t: int, lat: int, lon: int, alt: int, rel: int,
                                                vx: int, vy: int, vz: int, hdg: int, v1: bool,
                                                signed: bool, flip: int | None) -> None:
    tx: Any = (mavlink1 if v1 else mavlink).MAVLink(None, srcSystem=7, srcComponent=1)
    if signed and not v1:  # signed by somebody; with no key of ours, pymavlink takes it as it is
        tx.signing.secret_key = bytes(range(32))
        tx.signing.sign_outgoing = True
    frame = bytearray(tx.global_position_int_encode(t, lat, lon, alt, rel, vx, vy, vz, hdg).pack(tx))
    if flip is not None:  # a corrupted payload or CRC byte (never the header: framing)
        head = mc.HEADER_LEN_V1 if v1 else mc.HEADER_LEN_V2
        k = head + flip % (len(frame) - head - (mc.SIGNATURE_LEN if signed and not v1 else 0))
        frame[k] ^= 0x5A
    assert frame[0] == (mc.STX_V1 if v1 else mc.STX_V2)
    assert ours(bytes(frame)) == reference(bytes(frame))


def test_truncated_payload_is_zero_padded_like_pymavlink() -> None:
    tx = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    frame = tx.global_position_int_encode(1000, 473_977_418, 85_455_939, 500_000, 0, 0, 0, 0, 0).pack(tx)
    assert frame[1] < mc.GPI_PAYLOAD.size  # MAVLink 2 dropped the zero tail
    kind, ev = ours(frame)
    assert kind == "event" and ev == reference(frame)[1]
    assert ev.hdg_rad == 0.0 and ev.vel_ned_mps == (0.0, 0.0, 0.0)
