"""Neighbour table: communication range, staleness with a growing radius, the brake decision."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import GeoPoint, PlannerConfig, SwarmConfig
from companion.geodesy import EnuFrame
from companion.swarm.codec import PresenceChange, VehicleState
from companion.swarm.neighbours import STALE_RADIUS_CAP_M, NeighbourTable

ORIGIN = GeoPoint(47.0, 8.0, 500.0)
FRAME = EnuFrame(ORIGIN)
NOW = 1_734_000_000.0
PC = PlannerConfig()
SC = SwarmConfig(enabled=True, state_stale_s=2.0, brake_after_s=3.0)


def at(e: float, n: float, u: float = 20.0, **kw: Any) -> VehicleState:
    lat, lon, alt = FRAME.to_geodetic(np.array([e, n, u]))
    base: dict[str, Any] = dict(
        sysid=2, utc_ms=int(NOW * 1000), seq=1, lat_deg=float(lat), lon_deg=float(lon),
        alt_m=float(alt), vel_ned_mps=(1.0, 2.0, -0.5), travelled_m=50.0,
        goal=ORIGIN, status="flying",
    )
    base.update(kw)
    return VehicleState(**base)


def table(**kw: Any) -> NeighbourTable:
    return NeighbourTable(kw.pop("planner", PC), kw.pop("swarm", SC), FRAME, [1], 10.0)


OWN = np.array([[0.0, 0.0, 20.0]])


def test_state_becomes_a_planner_row_in_enu() -> None:
    t = table()
    assert t.update(at(100.0, -50.0), NOW)
    r = t.rows(OWN, NOW + 0.1)
    assert r.ids.tolist() == [2]
    np.testing.assert_allclose(r.pos[0], [100.0, -50.0, 20.0], atol=1e-3)
    np.testing.assert_allclose(r.vel[0], [2.0, 1.0, 0.5])  # NED (1, 2, -0.5) -> ENU
    np.testing.assert_allclose(r.goals[0], [0.0, 0.0, 0.0], atol=1e-6)
    assert r.travelled_m[0] == 50.0 and r.acts[0] and not r.stale[0] and r.extra_radius_m[0] == 0.0


def test_own_sysid_is_ignored() -> None:
    t = table()
    assert not t.update(at(10.0, 0.0, sysid=1), NOW)
    assert t.rows(OWN, NOW).n == 0 and t.ignored_own == 1


def test_beyond_communication_range_is_not_a_neighbour() -> None:
    t = table(planner=PlannerConfig(communication_range_m=500.0))
    t.update(at(499.0, 0.0, sysid=2), NOW)
    t.update(at(0.0, 501.0, sysid=3), NOW)
    assert t.rows(OWN, NOW).ids.tolist() == [2]
    # Range counts from the nearest own vehicle.
    two = np.array([[0.0, 0.0, 20.0], [0.0, 400.0, 20.0]])
    assert t.rows(two, NOW).ids.tolist() == [2, 3]


def test_stale_state_repels_with_a_growing_capped_radius_and_does_not_act() -> None:
    t = table()
    t.update(at(100.0, 0.0), NOW)
    assert t.rows(OWN, NOW + 2.0).extra_radius_m[0] == 0.0
    r = t.rows(OWN, NOW + 3.0)
    assert r.stale[0] and not r.acts[0]
    assert r.extra_radius_m[0] == pytest.approx(30.0)
    assert t.rows(OWN, NOW + 1000.0).extra_radius_m[0] == STALE_RADIUS_CAP_M


def test_only_a_flying_neighbour_is_expected_to_yield() -> None:
    t = table()
    t.update(at(100.0, 0.0, sysid=2, status="arrived"), NOW)
    t.update(at(100.0, 10.0, sysid=3, status="braking"), NOW)
    t.update(at(100.0, 20.0, sysid=4), NOW)
    assert t.rows(OWN, NOW).acts.tolist() == [False, False, True]


def test_brake_when_silent_while_a_neighbour_was_near() -> None:
    t = table()
    assert not t.brake(OWN, NOW + 100.0).any()  # never heard anyone: nothing to fear
    t.update(at(150.0, 0.0), NOW)
    assert t.near_m == pytest.approx(15.0 + 100.0 + 2 * 10.0 * 3.0)
    assert not t.brake(OWN, NOW + 3.0)[0]
    assert t.brake(OWN, NOW + 3.1)[0]
    far = np.array([[0.0, 0.0, 20.0], [5000.0, 0.0, 20.0]])
    assert t.brake(far, NOW + 3.1).tolist() == [True, False]
    # A fresh state releases the brake.
    t.update(at(140.0, 0.0, seq=2, utc_ms=int((NOW + 3.2) * 1000)), NOW + 3.2)
    assert not t.brake(OWN, NOW + 3.3)[0]


def test_no_brake_for_a_neighbour_that_said_offline_or_when_disabled() -> None:
    t = table()
    t.update(at(50.0, 0.0), NOW)
    t.set_presence(PresenceChange(2, "offline"))
    assert not t.brake(OWN, NOW + 10.0)[0]
    assert t.rows(OWN, NOW + 10.0).n == 1  # still repels: the aircraft may still be there
    t2 = NeighbourTable(PC, SwarmConfig(enabled=True, brake_enabled=False), FRAME, [1], 10.0)
    t2.update(at(50.0, 0.0), NOW)
    assert not t2.brake(OWN, NOW + 10.0)[0]


@settings(max_examples=150, deadline=None)
@given(
    lat=st.floats(-90, 90), lon=st.floats(-180, 180), alt=st.floats(-1000, 50000),
    v=st.tuples(*[st.floats(-150, 150)] * 3), age=st.floats(-2.0, 1e6),
    status=st.sampled_from(["flying", "holding", "braking", "arrived", "manual"]),
)
def test_any_valid_state_gives_finite_rows_and_a_bounded_radius(
    lat: float, lon: float, alt: float, v: tuple[float, float, float], age: float, status: str
) -> None:
    t = NeighbourTable(PC, SC, FRAME, [1], 10.0)
    s = VehicleState(2, int(NOW * 1000), 1, lat, lon, alt, v, 0.0, GeoPoint(lat, lon, alt),
                     status)  # type: ignore[arg-type]
    t.update(s, NOW)
    far_own = np.array([[0.0, 0.0, 20.0]])
    r = t.rows(far_own, NOW + age)
    for a in (r.pos, r.vel, r.goals, r.extra_radius_m):
        assert np.all(np.isfinite(a))
    assert np.all((r.extra_radius_m >= 0.0) & (r.extra_radius_m <= STALE_RADIUS_CAP_M))
    assert t.brake(far_own, NOW + age).shape == (1,)
