"""Pure tier: the batched setpoint encoder is byte for byte the one-frame encoder, and routes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from companion.transport import MAX_DATAGRAM_BYTES, LinkCore


def _rows(seed: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    yaw = np.where(rng.random(k) < 0.5, np.nan, rng.uniform(-np.pi, np.pi, k))
    return (rng.integers(1, 256, k), rng.integers(0, 256, k), rng.normal(0.0, 8.0, (k, 3)), yaw)


def _one_by_one(p: mc.MavlinkPeer, ts: np.ndarray, tc: np.ndarray, boot_ms: int,
                vel: np.ndarray, yaw: np.ndarray) -> bytes:
    return b"".join(
        p.velocity_setpoint(int(s), int(c), boot_ms, tuple(v.tolist()),
                            None if np.isnan(y) else float(y))
        for s, c, v, y in zip(ts, tc, vel, yaw, strict=True))


@settings(max_examples=60, deadline=None)
@given(k=st.integers(0, 3 * mc.BATCH_MIN_FRAMES), seq=st.integers(0, 255),
       seed=st.integers(0, 2**32 - 1), boot_ms=st.integers(0, 2**33))
def test_batch_is_the_same_bytes_as_one_by_one(k: int, seq: int, seed: int, boot_ms: int) -> None:
    a, b = mc.MavlinkPeer(), mc.MavlinkPeer()
    a.mav.seq = b.mav.seq = seq  # the batch wraps the 8-bit sequence number like pack() does
    ts, tc, vel, yaw = _rows(seed, k)
    got = a.velocity_setpoints(ts, tc, boot_ms, vel, yaw)
    assert got == _one_by_one(b, ts, tc, boot_ms, vel, yaw)
    assert a.mav.seq == b.mav.seq == (seq + k) % 256
    assert a.counters.frames_out == k


def test_batch_decodes_with_pymavlink_field_by_field() -> None:
    ts, tc, vel, yaw = _rows(7, 30)
    blob = mc.MavlinkPeer().velocity_setpoints(ts, tc, 4321, vel, yaw)
    assert len(blob) == 30 * mc.SETPOINT_FRAME_BYTES
    msgs = mavlink.MAVLink(None).parse_buffer(blob)
    assert msgs is not None and len(msgs) == 30
    for m, s, c, v, y in zip(msgs, ts, tc, vel, yaw, strict=True):
        assert (m.target_system, m.target_component, m.coordinate_frame) == (s, c, 1)
        assert m.type_mask == (mc.TYPE_MASK_VELOCITY if np.isnan(y) else mc.TYPE_MASK_VELOCITY_YAW)
        assert m.time_boot_ms == 4321
        assert (m.vx, m.vy, m.vz) == pytest.approx(tuple(v), rel=1e-6)


def test_signed_batch_is_signed_frame_by_frame() -> None:
    sg = mc.Signing(bytes(range(32)), required=True)
    a = mc.MavlinkPeer(signing=sg, now_unix_s=1.7e9)
    b = mc.MavlinkPeer(signing=sg, now_unix_s=1.7e9)
    ts, tc, vel, yaw = _rows(3, 20)
    assert a.velocity_setpoints(ts, tc, 0, vel, yaw) == _one_by_one(b, ts, tc, 0, vel, yaw)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 80), seed=st.integers(0, 2**32 - 1), extra=st.integers(0, 255))
def test_crc_table_equals_the_x25_checksum(n: int, seed: int, extra: int) -> None:
    rows = np.random.default_rng(seed).integers(0, 256, (5, n), dtype=np.uint8)
    want = [mc.crc_x25(r.tobytes() + bytes((extra,))) for r in rows]
    assert mc.crc_x25_rows(rows, extra).tolist() == want


def test_link_batch_goes_to_each_sysid_sender_in_whole_frame_datagrams() -> None:
    link = LinkCore("udpin:127.0.0.1:14550", mc.MavlinkPeer, n_vehicles=100)
    hb = mc.MavlinkPeer(src_system=1, src_component=1)
    for sysid, addr in ((1, ("127.0.0.1", 5001)), (2, ("127.0.0.1", 5002))):
        hb.mav.srcSystem = sysid
        assert link.receive(hb.heartbeat(), addr, 0.0)
    ts = np.array([1, 2, 9] + [1] * 40, dtype=np.int64)  # 9 was never heard: no route
    k = ts.shape[0]
    sent = link.send_setpoints(ts, np.ones(k, np.int64), 0, np.zeros((k, 3)), np.full(k, np.nan))
    assert sent.tolist() == [True, True, False] + [True] * 40
    out = link.take()
    assert all(len(d) <= MAX_DATAGRAM_BYTES and len(d) % mc.SETPOINT_FRAME_BYTES == 0
               for _, d in out)
    by_addr: dict[object, list[int]] = {}
    for addr, data in out:
        msgs = mavlink.MAVLink(None).parse_buffer(data)
        assert msgs is not None
        by_addr.setdefault(addr, []).extend(m.target_system for m in msgs)
    assert by_addr == {("127.0.0.1", 5001): [1] * 41, ("127.0.0.1", 5002): [2]}
