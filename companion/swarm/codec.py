"""Sans-IO swarm payloads: topics, JSON encode/decode, and the checks a received state must pass.

No sockets, no asyncio, no clock: the caller passes the time. Every refusal is a
``Rejected`` with a reason from ``REASONS`` and is counted by ``StateValidator``.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from dataclasses import dataclass
from typing import Literal, cast, get_args

from companion.config import GeoPoint
from companion.errors import CompanionError
from companion.strictjson import JsonRejected, json_object

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 2048  # a state is ~300 bytes; anything far larger is not ours
MIN_SYSID, MAX_SYSID = 1, 255  # MAVLink system ids (0 is broadcast)
MAX_SEQ = 2**53 - 1  # largest integer every JSON implementation keeps exact
MIN_ALT_M, MAX_ALT_M = -1000.0, 50000.0  # WGS-84 heights a multirotor can report
MAX_SPEED_COMPONENT_MPS = 150.0  # per NED axis; GLOBAL_POSITION_INT's int16 cm/s tops at 327
MAX_TRAVELLED_M = 1e8
LAT_DECIMALS = 8  # ~1 mm: the planner works in metres, no need to ship float noise
ALT_DECIMALS = 3
VEL_DECIMALS = 3

Status = Literal["flying", "holding", "braking", "arrived", "manual"]
STATUSES: tuple[str, ...] = get_args(Status)
Presence = Literal["online", "offline"]
ONLINE: bytes = b"online"
OFFLINE: bytes = b"offline"
Kind = Literal["state", "status"]

Reason = Literal[
    "too_large",  # payload over MAX_PAYLOAD_BYTES
    "not_json",  # not UTF-8 JSON (NaN and Infinity literals included)
    "bad_schema",  # not an object, a field missing, extra or of the wrong type
    "bad_version",  # schema is not SCHEMA_VERSION
    "bad_value",  # NaN, infinite or out of range
    "bad_topic",  # not a state, status (or command) topic of this swarm (vehicle/... or cell/...)
    "sysid_mismatch",  # payload sysid differs from the topic's
    "from_future",  # stamped later than now + max_clock_skew_s
    "too_old",  # stamped earlier than now - max_clock_skew_s (replay, clock skew)
    "seq_backwards",  # sequence number below the last accepted one
    "duplicate",  # sequence number equal to the last accepted one
    "bad_status",  # status payload is neither online nor offline
]
REASONS: tuple[str, ...] = get_args(Reason)

_FIELDS = frozenset(
    {"schema", "sysid", "utc_ms", "seq", "lat_deg", "lon_deg", "alt_m", "vel_ned_mps",
     "travelled_m", "goal", "status"}
)
_GOAL_FIELDS = frozenset({"lat_deg", "lon_deg", "alt_m"})
_SYSID_TEXT = re.compile(r"[1-9][0-9]{0,2}")  # canonical decimal: "007" is not 7
_CELL_TEXT = re.compile(r"0|-?[1-9][0-9]{0,6}")  # canonical: no "+1", "-0" or "01"
MAX_CELL_INDEX = 10**6  # |cx|, |cy|: 10^6 cells of >= 100 m is beyond any ENU frame we fly


class PayloadRejected(CompanionError):
    """A received message failed a check: carries the reason (see REASONS) and a detail."""

    def __init__(self, reason: Reason, detail: str) -> None:
        self.reason: Reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True)
class VehicleState:
    """One vehicle's state as published: geodetic (WGS-84), NED velocity, UTC milliseconds."""

    sysid: int
    utc_ms: int  # when the position was measured, UTC
    seq: int  # per publisher, strictly increasing
    lat_deg: float
    lon_deg: float
    alt_m: float  # above mean sea level
    vel_ned_mps: tuple[float, float, float]
    travelled_m: float  # since start (Algorithm 1)
    goal: GeoPoint
    status: Status
    schema: int = SCHEMA_VERSION


@dataclass(frozen=True)
class Topics:
    """The topic names of one swarm: ``<prefix>/<swarm>/vehicle/<sysid>/<kind>``.

    Kinds: ``state`` and ``status`` (published by the vehicle's daemon, read by everyone),
    ``command`` (written by an operator, read by the vehicle's daemon only) and ``result``
    (the daemon's answer to a command, read by operators). With cells (spatial sharding)
    states go to ``<prefix>/<swarm>/cell/<cx>/<cy>/<sysid>/state`` instead.
    """

    prefix: str
    swarm: str

    @property
    def base(self) -> str:
        """``<prefix>/<swarm>/vehicle``."""
        return f"{self.prefix}/{self.swarm}/vehicle"

    def state(self, sysid: int) -> str:
        """The state topic of ``sysid`` (published at the planner rate, QoS 0, not retained)."""
        return f"{self.base}/{sysid}/state"

    def status(self, sysid: int) -> str:
        """The presence topic of ``sysid`` (retained online/offline, also the last will)."""
        return f"{self.base}/{sysid}/status"

    def command(self, sysid: int) -> str:
        """The command topic of ``sysid`` (goto, route, hold, resume; QoS 1, never retained)."""
        return f"{self.base}/{sysid}/command"

    def result(self, sysid: int) -> str:
        """The answers to ``sysid``'s commands (QoS 1, not retained)."""
        return f"{self.base}/{sysid}/result"

    @property
    def cell_base(self) -> str:
        """``<prefix>/<swarm>/cell``."""
        return f"{self.prefix}/{self.swarm}/cell"

    def cell_state(self, cell: tuple[int, int], sysid: int) -> str:
        """The state topic of ``sysid`` while it is in ``cell`` (cells on)."""
        return f"{self.cell_base}/{cell[0]}/{cell[1]}/{sysid}/state"

    def cell_states(self, cell: tuple[int, int]) -> str:
        """Subscription filter for every state published in one cell."""
        return f"{self.cell_base}/{cell[0]}/{cell[1]}/+/state"

    def all_cell_states(self) -> str:
        """Every cell's states (an ACL pattern; a companion subscribes cell by cell)."""
        return f"{self.cell_base}/+/+/+/state"

    def own_cell_states(self, sysid: int) -> str:
        """``sysid``'s state in any cell (its ACL write pattern)."""
        return f"{self.cell_base}/+/+/{sysid}/state"

    def all_states(self) -> str:
        """Subscription filter for every vehicle's state."""
        return f"{self.base}/+/state"

    def all_statuses(self) -> str:
        """Subscription filter for every vehicle's presence."""
        return f"{self.base}/+/status"

    def all_commands(self) -> str:
        """Every vehicle's command topic (an operator's ACL pattern)."""
        return f"{self.base}/+/command"

    def all_results(self) -> str:
        """Every vehicle's result topic (an operator's ACL pattern)."""
        return f"{self.base}/+/result"

    def parse(self, topic: str) -> tuple[int, Kind]:
        """Return (sysid, kind) of a topic of this swarm; PayloadRejected("bad_topic") otherwise."""
        if topic.startswith(self.cell_base + "/"):
            return self.parse_cell(topic)[1], "state"
        sysid, kind = self._split(topic, ("state", "status"))
        return sysid, "state" if kind == "state" else "status"

    def parse_cell(self, topic: str) -> tuple[tuple[int, int], int]:
        """(cell, sysid) of a cell state topic; PayloadRejected("bad_topic") otherwise."""
        head = self.cell_base + "/"
        parts = topic[len(head):].split("/") if topic.startswith(head) else []
        if (len(parts) != 4 or parts[3] != "state" or not _CELL_TEXT.fullmatch(parts[0])
                or not _CELL_TEXT.fullmatch(parts[1]) or not _SYSID_TEXT.fullmatch(parts[2])):
            raise PayloadRejected("bad_topic", f"unexpected topic {topic[:120]!r}")
        cx, cy, sysid = int(parts[0]), int(parts[1]), int(parts[2])
        if max(abs(cx), abs(cy)) > MAX_CELL_INDEX:
            raise PayloadRejected("bad_topic", f"cell ({cx}, {cy}) out of range")
        if sysid > MAX_SYSID:
            raise PayloadRejected("bad_topic", f"system id {sysid} out of range")
        return (cx, cy), sysid

    def parse_command(self, topic: str) -> int:
        """The system id of a command topic of this swarm; PayloadRejected("bad_topic") otherwise."""
        return self._split(topic, ("command",))[0]

    def _split(self, topic: str, kinds: tuple[str, ...]) -> tuple[int, str]:
        head = self.base + "/"
        if not topic.startswith(head):
            raise PayloadRejected("bad_topic", f"not under {head}")
        sysid_text, sep, kind = topic[len(head):].partition("/")
        if not sep or kind not in kinds or not _SYSID_TEXT.fullmatch(sysid_text):
            raise PayloadRejected("bad_topic", f"unexpected topic {topic[:120]!r}")
        sysid = int(sysid_text)
        if sysid > MAX_SYSID:
            raise PayloadRejected("bad_topic", f"system id {sysid} out of range")
        return sysid, kind


# -- encode -----------------------------------------------------------------------------------


def encode_state(s: VehicleState) -> bytes:
    """Compact JSON of a state; ValueError for a value decode_state would refuse (NaN, range)."""
    _check_state(s)
    doc = {
        "schema": s.schema,
        "sysid": s.sysid,
        "utc_ms": s.utc_ms,
        "seq": s.seq,
        "lat_deg": round(s.lat_deg, LAT_DECIMALS),
        "lon_deg": round(s.lon_deg, LAT_DECIMALS),
        "alt_m": round(s.alt_m, ALT_DECIMALS),
        "vel_ned_mps": [round(v, VEL_DECIMALS) for v in s.vel_ned_mps],
        "travelled_m": round(s.travelled_m, ALT_DECIMALS),
        "goal": {
            "lat_deg": round(s.goal.lat_deg, LAT_DECIMALS),
            "lon_deg": round(s.goal.lon_deg, LAT_DECIMALS),
            "alt_m": round(s.goal.alt_m, ALT_DECIMALS),
        },
        "status": s.status,
    }
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("ascii")


def _check_state(s: VehicleState) -> None:
    try:
        _validate(s)
    except PayloadRejected as exc:
        raise ValueError(f"cannot encode state of sysid {s.sysid}: {exc}") from None


# -- decode -----------------------------------------------------------------------------------


def decode_state(payload: bytes) -> VehicleState:
    """Parse and range-check a state payload (no time or sequence checks); PayloadRejected."""
    try:
        doc = json_object(payload, MAX_PAYLOAD_BYTES)
    except JsonRejected as exc:
        raise PayloadRejected(exc.reason, exc.detail) from None
    if "schema" not in doc:
        raise PayloadRejected("bad_schema", "schema is missing")
    if not _is_int(doc["schema"]) or doc["schema"] != SCHEMA_VERSION:
        raise PayloadRejected("bad_version", f"schema {doc['schema']!r}, expected {SCHEMA_VERSION}")
    keys = set(doc)
    if keys != _FIELDS:
        missing, extra = sorted(_FIELDS - keys), sorted(keys - _FIELDS)
        raise PayloadRejected("bad_schema", f"missing {missing}, unexpected {extra[:5]}")
    goal = doc["goal"]
    if not isinstance(goal, dict) or set(goal) != _GOAL_FIELDS:
        raise PayloadRejected("bad_schema", "goal must be {lat_deg, lon_deg, alt_m}")
    vel = doc["vel_ned_mps"]
    if not isinstance(vel, list) or len(vel) != 3 or not all(_is_number(v) for v in vel):
        raise PayloadRejected("bad_schema", "vel_ned_mps must be 3 numbers")
    for name in ("sysid", "utc_ms", "seq"):
        if not _is_int(doc[name]):
            raise PayloadRejected("bad_schema", f"{name} must be an integer")
    for name in ("lat_deg", "lon_deg", "alt_m", "travelled_m"):
        if not _is_number(doc[name]):
            raise PayloadRejected("bad_schema", f"{name} must be a number")
    for name in ("lat_deg", "lon_deg", "alt_m"):
        if not _is_number(goal[name]):
            raise PayloadRejected("bad_schema", f"goal.{name} must be a number")
    if not isinstance(doc["status"], str):
        raise PayloadRejected("bad_schema", "status must be a string")
    if doc["status"] not in STATUSES:
        raise PayloadRejected("bad_value", f"status {doc['status'][:32]!r} not one of {STATUSES}")
    s = VehicleState(
        sysid=doc["sysid"],
        utc_ms=doc["utc_ms"],
        seq=doc["seq"],
        lat_deg=float(doc["lat_deg"]),
        lon_deg=float(doc["lon_deg"]),
        alt_m=float(doc["alt_m"]),
        vel_ned_mps=(float(vel[0]), float(vel[1]), float(vel[2])),
        travelled_m=float(doc["travelled_m"]),
        goal=GeoPoint(float(goal["lat_deg"]), float(goal["lon_deg"]), float(goal["alt_m"])),
        status=cast(Status, doc["status"]),  # checked against STATUSES above
    )
    _validate(s)
    return s


def decode_presence(payload: bytes) -> Presence:
    """``online`` or ``offline``; PayloadRejected("bad_status") for anything else."""
    if payload == ONLINE:
        return "online"
    if payload == OFFLINE:
        return "offline"
    raise PayloadRejected("bad_status", f"{payload[:32]!r} is neither online nor offline")


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _validate(s: VehicleState) -> None:
    """Range checks shared by encode and decode (so we never publish what peers refuse)."""
    if not MIN_SYSID <= s.sysid <= MAX_SYSID:
        raise PayloadRejected("bad_value", f"sysid {s.sysid} outside [{MIN_SYSID}, {MAX_SYSID}]")
    if not 0 <= s.seq <= MAX_SEQ:
        raise PayloadRejected("bad_value", f"seq {s.seq} outside [0, 2^53)")
    if not 0 <= s.utc_ms <= MAX_SEQ:
        raise PayloadRejected("bad_value", f"utc_ms {s.utc_ms} out of range")
    _check_geo("", s.lat_deg, s.lon_deg, s.alt_m)
    _check_geo("goal.", s.goal.lat_deg, s.goal.lon_deg, s.goal.alt_m)
    for v in s.vel_ned_mps:
        if not (math.isfinite(v) and abs(v) <= MAX_SPEED_COMPONENT_MPS):
            raise PayloadRejected("bad_value", f"vel_ned_mps component {v} out of range")
    if not (math.isfinite(s.travelled_m) and 0.0 <= s.travelled_m <= MAX_TRAVELLED_M):
        raise PayloadRejected("bad_value", f"travelled_m {s.travelled_m} out of range")
    if s.status not in STATUSES:
        raise PayloadRejected("bad_value", f"status {s.status!r} not one of {STATUSES}")


def _check_geo(where: str, lat: float, lon: float, alt: float) -> None:
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise PayloadRejected("bad_value", f"{where}lat_deg {lat} out of range")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise PayloadRejected("bad_value", f"{where}lon_deg {lon} out of range")
    if not (math.isfinite(alt) and MIN_ALT_M <= alt <= MAX_ALT_M):
        raise PayloadRejected("bad_value", f"{where}alt_m {alt} out of range")


# -- validation with memory -------------------------------------------------------------------


@dataclass(frozen=True)
class Rejected:
    """A refused message: why, and from which topic (for the log)."""

    reason: Reason
    detail: str
    topic: str


@dataclass(frozen=True)
class PresenceChange:
    """A vehicle's retained presence: online or offline (its last will)."""

    sysid: int
    presence: Presence


class StateValidator:
    """Checks received messages against topic, clock and sequence; counts every refusal.

    A sequence number at or below the last accepted one is refused, except after
    ``resync_after_s`` of silence from that vehicle: a restarted publisher starts again
    from a lower number, and by then its old state is stale anyway (docs/swarm.md).
    """

    def __init__(self, topics: Topics, max_clock_skew_s: float, resync_after_s: float) -> None:
        self.topics = topics
        self.max_clock_skew_s = max_clock_skew_s
        self.resync_after_s = resync_after_s
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.resyncs = 0
        self._last: dict[int, tuple[int, float]] = {}  # sysid -> (seq, accepted at, UTC s)

    def check(self, topic: str, payload: bytes, now_utc_s: float) -> VehicleState | PresenceChange | Rejected:
        """Return the accepted state or presence change, or a counted Rejected."""
        try:
            sysid, kind = self.topics.parse(topic)
            if kind == "status":
                presence = decode_presence(payload)
                self.accepted += 1
                return PresenceChange(sysid, presence)
            s = decode_state(payload)
            self._check_state(sysid, s, now_utc_s)
        except PayloadRejected as exc:
            self.rejected[exc.reason] += 1
            return Rejected(exc.reason, exc.detail, topic[:200])
        self._last[s.sysid] = (s.seq, now_utc_s)
        self.accepted += 1
        return s

    def _check_state(self, topic_sysid: int, s: VehicleState, now_utc_s: float) -> None:
        if s.sysid != topic_sysid:
            raise PayloadRejected("sysid_mismatch", f"payload sysid {s.sysid} on topic of {topic_sysid}")
        skew = s.utc_ms / 1000.0 - now_utc_s
        if skew > self.max_clock_skew_s:
            raise PayloadRejected("from_future", f"sysid {s.sysid} stamped {skew:.3f} s ahead")
        if skew < -self.max_clock_skew_s:
            raise PayloadRejected("too_old", f"sysid {s.sysid} stamped {-skew:.3f} s ago")
        last = self._last.get(s.sysid)
        if last is not None and s.seq <= last[0]:
            if now_utc_s - last[1] <= self.resync_after_s:
                reason: Reason = "duplicate" if s.seq == last[0] else "seq_backwards"
                raise PayloadRejected(reason, f"sysid {s.sysid} seq {s.seq} after {last[0]}")
            self.resyncs += 1

    def summary(self) -> str:
        """One line: accepted and rejected counts by reason."""
        rej = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())) or "none"
        return f"accepted {self.accepted}, rejected: {rej}"
