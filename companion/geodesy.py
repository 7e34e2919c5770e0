"""WGS-84 geodetic <-> ECEF <-> local ENU, vectorised; ENU <-> NED lives here and only here."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class GeoPoint:
    """A WGS-84 point: latitude and longitude in degrees, altitude in metres above MSL."""

    lat_deg: float
    lon_deg: float
    alt_m: float


WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)


def geodetic_to_ecef(lat_deg: FloatArray, lon_deg: FloatArray, alt_m: FloatArray) -> FloatArray:
    """Return ECEF (..., 3) in metres for WGS-84 latitude, longitude (deg) and height (m)."""
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(alt_m, dtype=np.float64)
    sl, cl = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sl * sl)
    x = (n + h) * cl * np.cos(lon)
    y = (n + h) * cl * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * sl
    return np.stack([x, y, z], axis=-1)


def ecef_to_geodetic(ecef: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return (lat_deg, lon_deg, alt_m) for ECEF (..., 3); Bowring's method with two refinements."""
    e = np.asarray(ecef, dtype=np.float64)
    x, y, z = e[..., 0], e[..., 1], e[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    # Bowring's initial parametric latitude, then Newton-like refinement: sub-mm everywhere
    # from the surface to orbit.
    beta = np.arctan2(z * WGS84_A_M, p * WGS84_B_M)
    lat = np.arctan2(
        z + WGS84_EP2 * WGS84_B_M * np.sin(beta) ** 3,
        p - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3,
    )
    for _ in range(2):
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
        lat = np.arctan2(
            z + WGS84_EP2 * WGS84_B_M * np.sin(beta) ** 3,
            p - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3,
        )
    sl = np.sin(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sl * sl)
    cl = np.cos(lat)
    # Height: well conditioned at every latitude (blend of the p- and z-based forms).
    alt = p * cl + z * sl - WGS84_A_M * WGS84_A_M / n
    return np.degrees(lat), np.degrees(lon), alt


def _rotation(origin: GeoPoint) -> FloatArray:
    """Rows are the E, N, U unit vectors at the origin, in ECEF."""
    lat = np.radians(origin.lat_deg)
    lon = np.radians(origin.lon_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array(
        [
            [-so, co, 0.0],
            [-sl * co, -sl * so, cl],
            [cl * co, cl * so, sl],
        ]
    )


class EnuFrame:
    """A local ENU frame tangent to WGS-84 at ``origin``; converts whole arrays at once."""

    def __init__(self, origin: GeoPoint) -> None:
        self.origin = origin
        self._r = _rotation(origin)
        self._o = geodetic_to_ecef(
            np.array(origin.lat_deg), np.array(origin.lon_deg), np.array(origin.alt_m)
        )

    def from_geodetic(
        self, lat_deg: FloatArray, lon_deg: FloatArray, alt_m: FloatArray
    ) -> FloatArray:
        """Return ENU (..., 3) metres for geodetic arrays."""
        d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - self._o
        return d @ self._r.T

    def to_geodetic(self, enu: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (lat_deg, lon_deg, alt_m) for ENU (..., 3) metres."""
        ecef = np.asarray(enu, dtype=np.float64) @ self._r + self._o
        return ecef_to_geodetic(ecef)

    def point(self, p: GeoPoint) -> FloatArray:
        """Return the ENU (3,) of one geodetic point."""
        return self.from_geodetic(np.array(p.lat_deg), np.array(p.lon_deg), np.array(p.alt_m))


def enu_to_ned(v: FloatArray) -> FloatArray:
    """(e, n, u) -> (n, e, -u) for (..., 3) arrays; also NED -> ENU (the map is its own inverse)."""
    a = np.asarray(v, dtype=np.float64)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


ned_to_enu = enu_to_ned
