"""MAVLink frames on the wire: the splitter that finds them (and drops unwanted ids before
pymavlink decodes anything), their checksums and their signatures.

Part of the sans-IO MAVLink core (companion.mavlink re-exports every name).
"""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass, field
from functools import cache

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink_defs import (
    CRC_LEN,
    GPI_CRC_EXTRA,
    GPI_PAYLOAD,
    HEADER_LEN_V1,
    HEADER_LEN_V2,
    IFLAG_SIGNED,
    KNOWN_IDS,
    MAX_BUFFER_BYTES,
    SIGNATURE_LEN,
    STX_V1,
    STX_V2,
    WANTED_IDS,
)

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
        # Where datagrams began that arrived with an unfinished frame pending (buffer offsets).
        self._marks: list[int] = []

    def feed(self, data: bytes, *, datagram: bool = False) -> None:
        """Append received bytes (frames are taken out with ``next_frame``).

        ``datagram``: ``data`` is one whole datagram. A frame begun in an earlier datagram is
        then taken only if its checksum is right (a serial-to-UDP bridge may split frames);
        otherwise it was a stray start marker and the scan goes on where this datagram began,
        so it cannot swallow the real datagrams after it.
        """
        self.counters.bytes_in += len(data)
        if self._pos:
            del self._buf[: self._pos]
            self._marks = [m - self._pos for m in self._marks if m > self._pos]
            self._pos = 0
        if datagram and self._buf:
            if _opens_with_a_frame(data):  # the datagram is whole frames: nothing spans into it
                self.counters.garbage_bytes += len(self._buf)
                self._buf.clear()
                self._marks.clear()
            else:
                self._marks.append(len(self._buf))
        self._buf += data
        if len(self._buf) > MAX_BUFFER_BYTES:
            self.counters.garbage_bytes += len(self._buf)
            self._buf.clear()
            self._marks.clear()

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
                if self._marks and self._marks[0] < i + total:
                    mark = self._spanned(i, total, msgid)
                    if mark is not None:
                        c.garbage_bytes += mark - i
                        i = mark
                        continue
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

    def _spanned(self, i: int, total: int, msgid: int) -> int | None:
        """Where to go on if the frame at ``i`` runs into a later datagram and is not real.

        None: it ends within its own datagram, or its checksum is right.
        """
        marks = self._marks
        while marks and marks[0] <= i:
            del marks[0]  # datagrams begun before this frame: it does not run into them
        if not marks or marks[0] >= i + total:
            return None
        signed = self._buf[i] == STX_V2 and bool(self._buf[i + 2] & IFLAG_SIGNED)
        return None if _known_and_checked(msgid, signed, bytes(self._buf[i:i + total])) \
            else marks[0]

    def reject(self, frame: Frame) -> None:
        """A wanted frame failed its CRC: rescan from its second byte (it may be garbage)."""
        self._pos = frame.offset + 1


def _opens_with_a_frame(data: bytes) -> bool:
    """True if ``data`` starts with a whole MAVLink frame of a known id whose checksum is right."""
    if len(data) < HEADER_LEN_V1 + CRC_LEN or data[0] not in (STX_V1, STX_V2):
        return False
    if data[0] == STX_V2:
        if len(data) < HEADER_LEN_V2 + CRC_LEN or data[2] & ~IFLAG_SIGNED:
            return False
        signed = bool(data[2] & IFLAG_SIGNED)
        total = HEADER_LEN_V2 + data[1] + CRC_LEN + (SIGNATURE_LEN if signed else 0)
        msgid = data[7] | (data[8] << 8) | (data[9] << 16)
    else:
        signed = False
        total = HEADER_LEN_V1 + data[1] + CRC_LEN
        msgid = data[5]
    return len(data) >= total and _known_and_checked(msgid, signed, bytes(data[:total]))


def _known_and_checked(msgid: int, signed: bool, data: bytes) -> bool:
    """True if a whole frame's id is in the dialect and its checksum is right."""
    info = mavlink.mavlink_map.get(msgid)
    return info is not None and frame_crc_ok(Frame(msgid, 0, 0, signed, data, 0), info.crc_extra)


def _payload_end(fr: Frame) -> int:
    """Where a whole frame's payload ends (its CRC starts)."""
    return len(fr.data) - CRC_LEN - (SIGNATURE_LEN if fr.signed else 0)


def frame_crc_ok(fr: Frame, crc_extra: int) -> bool:
    """True if a whole frame's checksum (header and payload, plus its CRC extra) is right."""
    d = fr.data
    end = _payload_end(fr)
    return crc_x25(d[1:end] + bytes((crc_extra,))) == d[end] | (d[end + 1] << 8)


def position_fields(fr: Frame) -> tuple[int, ...] | None:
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


def signing_refusal(fr: Frame, key: bytes, required: bool) -> str:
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
