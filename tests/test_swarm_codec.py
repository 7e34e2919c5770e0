"""Swarm payload codec and validator: literal payloads, and hostile values never get through."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import GeoPoint
from companion.swarm.codec import (
    MAX_PAYLOAD_BYTES,
    REASONS,
    PayloadRejected,
    PresenceChange,
    Rejected,
    StateValidator,
    Topics,
    VehicleState,
    decode_state,
    encode_state,
)

T = Topics("companion", "alpha")
NOW = 1_734_000_000.0  # UTC s

LITERAL = (
    b'{"schema":1,"sysid":2,"utc_ms":1734000000000,"seq":7,"lat_deg":47.3977419,'
    b'"lon_deg":8.5455938,"alt_m":508.25,"vel_ned_mps":[5.0,-0.5,0.1],"travelled_m":123.4,'
    b'"goal":{"lat_deg":47.4,"lon_deg":8.55,"alt_m":510.0},"status":"flying"}'
)


def state(**kw: Any) -> VehicleState:
    base: dict[str, Any] = dict(
        sysid=2, utc_ms=int(NOW * 1000), seq=7, lat_deg=47.3977419, lon_deg=8.5455938,
        alt_m=508.25, vel_ned_mps=(5.0, -0.5, 0.1), travelled_m=123.4,
        goal=GeoPoint(47.4, 8.55, 510.0), status="flying",
    )
    base.update(kw)
    return VehicleState(**base)


def validator() -> StateValidator:
    return StateValidator(T, max_clock_skew_s=2.0, resync_after_s=2.0)


def test_literal_payload_decodes_to_the_documented_fields() -> None:
    assert decode_state(LITERAL) == state()


def test_encode_is_compact_json_and_round_trips() -> None:
    raw = encode_state(state())
    assert raw == LITERAL
    assert decode_state(raw) == state()


def test_topics() -> None:
    assert T.state(12) == "companion/alpha/vehicle/12/state"
    assert T.status(12) == "companion/alpha/vehicle/12/status"
    assert T.all_states() == "companion/alpha/vehicle/+/state"
    assert T.parse("companion/alpha/vehicle/12/status") == (12, "status")
    for bad in ("companion/beta/vehicle/12/state", "companion/alpha/vehicle/012/state",
                "companion/alpha/vehicle/256/state", "companion/alpha/vehicle/0/state",
                "companion/alpha/vehicle/12/state/x", "companion/alpha/vehicle/12"):
        with pytest.raises(PayloadRejected) as e:
            T.parse(bad)
        assert e.value.reason == "bad_topic"


def test_encode_refuses_nan() -> None:
    with pytest.raises(ValueError, match="cannot encode"):
        encode_state(state(lat_deg=math.nan))


def _doc(**kw: Any) -> bytes:
    d = json.loads(LITERAL)
    d.update(kw)
    return json.dumps(d).encode()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xff\xfe", "not_json"),
        (b"{", "not_json"),
        (LITERAL.replace(b"508.25", b"NaN"), "not_json"),
        (LITERAL.replace(b"508.25", b"Infinity"), "not_json"),
        (b"[1,2]", "bad_schema"),
        (b'{"sysid":2}', "bad_schema"),
        (_doc(schema=2), "bad_version"),
        (_doc(schema="1"), "bad_version"),
        (_doc(extra=1), "bad_schema"),
        (_doc(sysid=True), "bad_schema"),
        (_doc(sysid=2.0), "bad_schema"),
        (_doc(vel_ned_mps=[1, 2]), "bad_schema"),
        (_doc(goal={"lat_deg": 1, "lon_deg": 2}), "bad_schema"),
        (_doc(lat_deg="47"), "bad_schema"),
        (_doc(lat_deg=91.0), "bad_value"),
        (_doc(lon_deg=-180.5), "bad_value"),
        (_doc(alt_m=1e9), "bad_value"),
        (_doc(vel_ned_mps=[1e6, 0, 0]), "bad_value"),
        (_doc(travelled_m=-1.0), "bad_value"),
        (_doc(sysid=0), "bad_value"),
        (_doc(sysid=300), "bad_value"),
        (_doc(seq=-1), "bad_value"),
        (_doc(status="exploded"), "bad_value"),
        (b" " * (MAX_PAYLOAD_BYTES + 1), "too_large"),
    ],
)
def test_bad_payloads_are_refused_with_a_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(PayloadRejected) as e:
        decode_state(payload)
    assert e.value.reason == reason
    v = validator()
    r = v.check(T.state(2), payload, NOW)
    assert isinstance(r, Rejected) and r.reason == reason
    assert v.rejected[reason] == 1


def test_sysid_that_disagrees_with_its_topic_is_rejected_and_counted() -> None:
    v = validator()
    r = v.check(T.state(3), LITERAL, NOW)
    assert isinstance(r, Rejected) and r.reason == "sysid_mismatch"
    assert v.rejected["sysid_mismatch"] == 1 and v.accepted == 0


@pytest.mark.parametrize(("offset_s", "reason"), [(2.5, "from_future"), (-2.5, "too_old")])
def test_timestamp_outside_the_skew_window_is_rejected(offset_s: float, reason: str) -> None:
    v = validator()
    r = v.check(T.state(2), encode_state(state(utc_ms=int((NOW + offset_s) * 1000))), NOW)
    assert isinstance(r, Rejected) and r.reason == reason
    ok = v.check(T.state(2), encode_state(state(utc_ms=int((NOW - 1.9) * 1000))), NOW)
    assert isinstance(ok, VehicleState)


def test_sequence_going_backwards_or_repeating_is_rejected() -> None:
    v = validator()
    assert isinstance(v.check(T.state(2), encode_state(state(seq=10)), NOW), VehicleState)
    r = v.check(T.state(2), encode_state(state(seq=9)), NOW + 0.1)
    assert isinstance(r, Rejected) and r.reason == "seq_backwards"
    r = v.check(T.state(2), encode_state(state(seq=10)), NOW + 0.1)
    assert isinstance(r, Rejected) and r.reason == "duplicate"
    assert isinstance(v.check(T.state(2), encode_state(state(seq=11)), NOW + 0.2), VehicleState)
    # Another vehicle's sequence is independent.
    assert isinstance(v.check(T.state(3), encode_state(state(sysid=3, seq=1)), NOW), VehicleState)
    assert v.rejected == {"seq_backwards": 1, "duplicate": 1}


def test_restarted_publisher_is_accepted_again_after_silence() -> None:
    v = validator()
    assert isinstance(v.check(T.state(2), encode_state(state(seq=500)), NOW), VehicleState)
    later = NOW + 2.5
    s = state(seq=0, utc_ms=int(later * 1000))
    assert isinstance(v.check(T.state(2), encode_state(s), later), VehicleState)
    assert v.resyncs == 1


def test_presence() -> None:
    v = validator()
    assert v.check(T.status(4), b"offline", NOW) == PresenceChange(4, "offline")
    assert v.check(T.status(4), b"online", NOW) == PresenceChange(4, "online")
    r = v.check(T.status(4), b"maybe", NOW)
    assert isinstance(r, Rejected) and r.reason == "bad_status"
    assert "bad_status 1" in v.summary()


# -- hypothesis: hostile input never raises anything but a counted rejection ------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
FIELDS = ["schema", "sysid", "utc_ms", "seq", "lat_deg", "lon_deg", "alt_m", "vel_ned_mps",
          "travelled_m", "goal", "status"]


@settings(max_examples=300, deadline=None)
@given(field=st.sampled_from(FIELDS), value=json_values)
def test_any_field_replaced_by_any_value_is_rejected_or_valid(field: str, value: Any) -> None:
    d = json.loads(LITERAL)
    d[field] = value
    payload = json.dumps(d).encode()  # json.dumps writes NaN as NaN: refused as not_json
    v = validator()
    r = v.check(T.state(2), payload, NOW)
    if isinstance(r, Rejected):
        assert r.reason in REASONS
        assert sum(v.rejected.values()) == 1
    else:
        assert isinstance(r, VehicleState)
        assert all(math.isfinite(x) for x in (r.lat_deg, r.lon_deg, r.alt_m, r.travelled_m, *r.vel_ned_mps))
        assert r.sysid == 2


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(max_size=400), topic=st.text(max_size=60))
def test_random_bytes_on_random_topics_are_counted_rejections(payload: bytes, topic: str) -> None:
    v = validator()
    r = v.check(topic, payload, NOW)
    if isinstance(r, Rejected):
        assert r.reason in REASONS
    assert sum(v.rejected.values()) + v.accepted == 1


@settings(max_examples=200, deadline=None)
@given(
    lat=st.floats(-90, 90), lon=st.floats(-180, 180), alt=st.floats(-1000, 50000),
    v=st.tuples(*[st.floats(-150, 150)] * 3), travelled=st.floats(0, 1e8),
    seq=st.integers(0, 2**53 - 1),
)
def test_every_valid_state_round_trips_within_rounding(
    lat: float, lon: float, alt: float, v: tuple[float, float, float], travelled: float, seq: int
) -> None:
    s = state(lat_deg=lat, lon_deg=lon, alt_m=alt, vel_ned_mps=v, travelled_m=travelled, seq=seq)
    d = decode_state(encode_state(s))
    assert d.seq == seq
    assert d.lat_deg == pytest.approx(lat, abs=1e-8)
    assert d.alt_m == pytest.approx(alt, abs=1e-3)
    assert dataclasses.replace(d, lat_deg=s.lat_deg, lon_deg=s.lon_deg, alt_m=s.alt_m,
                               vel_ned_mps=s.vel_ned_mps, travelled_m=s.travelled_m) == s
