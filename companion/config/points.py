"""Positions in the config: ENU metres from the origin or geodetic points, and the origin itself."""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.config.reader import Reader
from companion.geodesy import GeoPoint


@dataclass(frozen=True)
class Point:
    """A position given either in ENU metres from the origin or as a geodetic point."""

    enu: tuple[float, float, float] | None = None
    geo: GeoPoint | None = None


def read_geo(r: Reader, alt_default: float | None) -> GeoPoint | None:
    lat = r.number("lat_deg", math.nan, lo=-90.0, hi=90.0)
    lon = r.number("lon_deg", math.nan, lo=-180.0, hi=180.0)
    alt = r.number("alt_m", math.nan if alt_default is None else alt_default, lo=-500.0, hi=1e5)
    for name, v in (("lat_deg", lat), ("lon_deg", lon), ("alt_m", alt)):
        if math.isnan(v) and name not in r.table:
            r.error(name, "is required")
    if any(math.isnan(v) for v in (lat, lon, alt)):
        return None
    return GeoPoint(lat, lon, alt)


def read_point(r: Reader | None, *, horizontal: bool) -> Point | None:
    """Read ``{east_m, north_m, up_m}`` or ``{lat_deg, lon_deg, alt_m}``."""
    if r is None:
        return None
    enu_keys = {"east_m", "north_m", "up_m"}
    geo_keys = {"lat_deg", "lon_deg", "alt_m"}
    keys = set(r.table)
    if keys & enu_keys and keys & geo_keys:
        r.ctx.error(r.path, "give either east_m/north_m/up_m or lat_deg/lon_deg/alt_m, not both")
        return None
    out: Point | None
    if keys & geo_keys:
        g = read_geo(r, 0.0 if horizontal else None)
        out = Point(geo=g) if g else None
    else:
        e = r.number("east_m", math.nan, lo=-1e6, hi=1e6)
        n = r.number("north_m", math.nan, lo=-1e6, hi=1e6)
        u = r.number("up_m", 0.0, lo=-1e4, hi=1e5)
        for name, v in (("east_m", e), ("north_m", n)):
            if math.isnan(v) and name not in r.table:
                r.error(name, "is required")
        out = None if math.isnan(e) or math.isnan(n) else Point(enu=(e, n, u))
    r.done()
    return out


def read_origin(r: Reader | None) -> GeoPoint | None:
    if r is None:
        return None
    mode = r.choice("mode", "fixed" if "lat_deg" in r.table else "first-fix", ("fixed", "first-fix"))
    if mode == "first-fix":
        for k in ("lat_deg", "lon_deg", "alt_m"):
            if k in r.table:
                r.used.add(k)
                r.error(k, 'not allowed with mode = "first-fix"')
        r.done()
        return None
    g = read_geo(r, None)
    r.done()
    return g
