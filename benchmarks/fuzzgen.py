"""Hostile MAVLink input for the fuzz tests and `scripts/fuzz`: frames with any field values.

Frames are built from raw payload bytes with a correct CRC (and, given a key, a correct
signature), so every value a field can hold on the wire reaches the decoder, not only the
values pymavlink's encoders accept. A seeded numpy Generator drives the long run.
"""

from __future__ import annotations

import hashlib
import struct

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["mavlink"]  # re-exported for the tests' decoders

SIGNING_EPOCH_UNIX_S = 1420070400

# Message ids worth most of the effort: what the daemon and the stub act on.
DAEMON_IDS = (0, 33, 77, 253)  # HEARTBEAT, GLOBAL_POSITION_INT, COMMAND_ACK, STATUSTEXT
STUB_IDS = (84, 76, 75, 11, 20, 21, 23, 43, 44, 45, 111, 0)  # setpoint, commands, params, ...
ALL_IDS = tuple(sorted(mavlink.mavlink_map))


def frame_v2(msgid: int, payload: bytes, sysid: int = 1, compid: int = 1, seq: int = 0,
             key: bytes | None = None, link_id: int = 0, timestamp: int = 0) -> bytes:
    """A MAVLink 2 frame with a valid CRC for ``msgid`` (signed with ``key`` if given)."""
    cls = mavlink.mavlink_map.get(msgid)
    extra = cls.crc_extra if cls is not None else 0
    flags = 1 if key is not None else 0
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), flags, 0, seq & 0xFF, sysid & 0xFF,
                      compid & 0xFF, msgid & 0xFFFF, (msgid >> 16) & 0xFF)
    body = hdr + payload
    crc = mavlink.x25crc(body[1:])
    crc.accumulate(struct.pack("B", extra))
    out = body + struct.pack("<H", crc.crc)
    if key is not None:
        sig_head = struct.pack("<BQ", link_id, timestamp)[:7]
        h = hashlib.sha256(key + out + sig_head).digest()[:6]
        out += sig_head + h
    return out


def encode(msg: mavlink.MAVLink_message, sysid: int = 1, compid: int = 1) -> bytes:
    """Encode a pymavlink message (unsigned, MAVLink 2)."""
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    data: bytes = msg.pack(m)
    return data


def gpi_payload(time_boot_ms: int, lat: int, lon: int, alt: int, rel: int, vx: int, vy: int,
                vz: int, hdg: int) -> bytes:
    """GLOBAL_POSITION_INT payload from raw wire integers (wrapped to their field widths)."""
    return struct.pack("<IiiiihhhH", time_boot_ms & 0xFFFFFFFF, _i32(lat), _i32(lon), _i32(alt),
                       _i32(rel), _i16(vx), _i16(vy), _i16(vz), hdg & 0xFFFF)


def heartbeat_payload(custom_mode: int, mav_type: int = 2, autopilot: int = 3,
                      base_mode: int = 129 | 0, status: int = 4) -> bytes:
    """HEARTBEAT payload."""
    return struct.pack("<IBBBBB", custom_mode & 0xFFFFFFFF, mav_type & 0xFF, autopilot & 0xFF,
                       base_mode & 0xFF, status & 0xFF, 3)


def setpoint_payload(vals: tuple[float, ...], target: int = 1, mask: int = 3527,
                     frame: int = 1) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED payload: 11 floats (x..yaw_rate) in wire order."""
    x, y, z, vx, vy, vz, ax, ay, az, yaw, yr = vals
    return struct.pack("<I11fHBBB", 0, x, y, z, vx, vy, vz, ax, ay, az,
                       yaw, yr, mask, target, 1, frame)


def command_long_payload(command: int, params: tuple[float, ...], target: int = 1) -> bytes:
    """COMMAND_LONG payload with seven float params."""
    p = (*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
    return struct.pack("<fffffffHBBB", *p, command & 0xFFFF, target, 1, 0)


def _i32(v: int) -> int:
    return ((v + 2**31) % 2**32) - 2**31


def _i16(v: int) -> int:
    return ((v + 2**15) % 2**16) - 2**15


HOSTILE_FLOATS = (float("nan"), float("inf"), float("-inf"), 1e38, -1e38, 3.4e38, 1e-45, 0.0,
                  -0.0, 1e9, -1e9, 65535.0)
HOSTILE_INTS = (0, 1, -1, 2**31 - 1, -(2**31), 2**15 - 1, -(2**15), 65535, 910_000_000,
                -910_000_000, 1_800_000_001, 10**9)


def random_datagram(rng: np.random.Generator, ids: tuple[int, ...], sysids: tuple[int, ...],
                    valid: list[bytes]) -> bytes:
    """One hostile datagram: random bytes, a mutated or truncated valid frame, or any values."""
    kind = int(rng.integers(0, 6))
    if kind == 0:  # random bytes, sometimes starting with a start marker
        n = int(rng.integers(0, 300))
        b = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
        if n and rng.random() < 0.5:
            b[0] = 0xFD if rng.random() < 0.7 else 0xFE
        return bytes(b)
    if kind == 1:  # a valid frame truncated
        f = valid[int(rng.integers(0, len(valid)))]
        return f[: int(rng.integers(0, len(f) + 1))]
    if kind == 2:  # a valid frame with bytes flipped
        b = bytearray(valid[int(rng.integers(0, len(valid)))])
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
        return bytes(b)
    if kind == 3:  # a frame with a valid CRC and random payload (any field values)
        mid = ids[int(rng.integers(0, len(ids)))]
        n = int(rng.integers(0, 256))
        pl = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        return frame_v2(mid, pl, sysids[int(rng.integers(0, len(sysids)))], 1,
                        int(rng.integers(0, 256)))
    if kind == 4:  # hostile values in the fields the code reads
        sysid = sysids[int(rng.integers(0, len(sysids)))]
        pick = HOSTILE_INTS
        if rng.random() < 0.5:
            return frame_v2(33, gpi_payload(
                int(rng.choice(pick)) & 0xFFFFFFFF, int(rng.choice(pick)), int(rng.choice(pick)),
                int(rng.choice(pick)), int(rng.choice(pick)), int(rng.choice(pick)),
                int(rng.choice(pick)), int(rng.choice(pick)), int(rng.choice(pick))), sysid)
        fl = tuple(float(rng.choice(HOSTILE_FLOATS)) for _ in range(11))
        if rng.random() < 0.5:
            return frame_v2(84, setpoint_payload(fl, mask=int(rng.choice((3527, 3576, 2503, 1479,
                                                                          0, 65535)))), 255, 190)
        cmd = int(rng.choice((22, 176, 400, 511, 512, 246, 20, 21, 410, 520, 65535)))
        return frame_v2(76, command_long_payload(cmd, fl[:7]), 255, 190)
    # several valid frames glued together, maybe with garbage between
    parts = [valid[int(rng.integers(0, len(valid)))] for _ in range(int(rng.integers(2, 8)))]
    if rng.random() < 0.5:
        parts.insert(int(rng.integers(0, len(parts))), rng.integers(0, 256, 5,
                                                                   dtype=np.uint8).tobytes())
    return b"".join(parts)
