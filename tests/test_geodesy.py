"""Geodesy against pymap3d (an independent implementation), and round trips."""

from __future__ import annotations

import numpy as np
import pymap3d as pm
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import GeoPoint
from companion.geodesy import EnuFrame, ecef_to_geodetic, enu_to_ned, geodetic_to_ecef, ned_to_enu

ORIGINS = [
    GeoPoint(47.397742, 8.545594, 488.0),  # Zurich (PX4 SITL default)
    GeoPoint(-35.363261, 149.165230, 584.0),  # Canberra (ArduPilot SITL default)
    GeoPoint(78.2, 15.6, 10.0),  # Svalbard: high latitude
    GeoPoint(0.0, -179.99, 0.0),  # equator, next to the antimeridian
]


@pytest.mark.parametrize("origin", ORIGINS)
def test_enu_matches_pymap3d_to_1mm_out_to_20km(origin: GeoPoint) -> None:
    rng = np.random.default_rng(7)
    enu = rng.uniform(-20_000.0, 20_000.0, (2000, 3))
    enu[:, 2] = rng.uniform(-200.0, 3000.0, 2000)
    frame = EnuFrame(origin)
    lat, lon, alt = frame.to_geodetic(enu)
    e, n, u = pm.geodetic2enu(lat, lon, alt, origin.lat_deg, origin.lon_deg, origin.alt_m)
    assert np.max(np.abs(np.stack([e, n, u], axis=-1) - enu)) < 1e-3
    lat2, _lon2, alt2 = pm.enu2geodetic(
        enu[:, 0], enu[:, 1], enu[:, 2], origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    assert np.max(np.abs(lat2 - lat)) * 111_320.0 < 1e-3
    assert np.max(np.abs(alt2 - alt)) < 1e-3
    assert np.max(np.abs(frame.from_geodetic(lat, lon, alt) - enu)) < 1e-3


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-89.9, 89.9),
    st.floats(-180.0, 180.0),
    st.floats(-400.0, 20_000.0),
)
def test_ecef_round_trip(lat: float, lon: float, alt: float) -> None:
    ecef = geodetic_to_ecef(np.array(lat), np.array(lon), np.array(alt))
    x, y, z = pm.geodetic2ecef(lat, lon, alt)
    assert np.allclose(ecef, [x, y, z], atol=1e-4)
    lat2, lon2, alt2 = ecef_to_geodetic(ecef)
    assert abs(float(lat2) - lat) * 111_320.0 < 1e-3
    dlon = (float(lon2) - lon + 540.0) % 360.0 - 180.0
    assert abs(dlon) * 111_320.0 * np.cos(np.radians(lat)) < 1e-3
    assert abs(float(alt2) - alt) < 1e-3


def test_origin_maps_to_zero_and_axes_point_east_north_up() -> None:
    o = ORIGINS[0]
    f = EnuFrame(o)
    assert np.allclose(f.point(o), 0.0, atol=1e-6)
    north = f.point(GeoPoint(o.lat_deg + 0.001, o.lon_deg, o.alt_m))
    east = f.point(GeoPoint(o.lat_deg, o.lon_deg + 0.001, o.alt_m))
    up = f.point(GeoPoint(o.lat_deg, o.lon_deg, o.alt_m + 10.0))
    assert north[1] > 100.0 and abs(north[0]) < 1e-6
    assert east[0] > 70.0 and abs(east[1]) < 0.01
    assert abs(up[2] - 10.0) < 1e-6


def test_enu_ned_swap_is_its_own_inverse() -> None:
    v = np.array([[1.0, 2.0, 3.0], [-4.0, 5.0, -6.0]])
    assert np.array_equal(enu_to_ned(v), [[2.0, 1.0, -3.0], [5.0, -4.0, 6.0]])
    assert np.array_equal(ned_to_enu(enu_to_ned(v)), v)
