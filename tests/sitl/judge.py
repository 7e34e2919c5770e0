"""Judging a real-autopilot flight on the autopilots' own positions (the monitors' samples).

ENU conversions use pymap3d, an implementation independent of ``companion.geodesy``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import NDArray
from shapely.geometry import Point, Polygon

from tests.sitl.monitor import Sample

FloatArray = NDArray[np.float64]
GRID_S = 0.1  # tracks are compared at common instants this far apart


@dataclass(frozen=True)
class Track:
    """One vehicle's samples in the flight's ENU frame: ``t`` (N,) s, ``enu`` (N, 3) m."""

    sysid: int
    t: FloatArray
    enu: FloatArray

    @classmethod
    def from_samples(cls, sysid: int, samples: Sequence[Sample],
                     origin: tuple[float, float, float]) -> Track:
        """Samples (geodetic, AMSL) to ENU metres from ``origin`` (lat, lon, alt AMSL)."""
        if not samples:
            return cls(sysid, np.zeros(0), np.zeros((0, 3)))
        lat = np.array([s.lat_deg for s in samples])
        lon = np.array([s.lon_deg for s in samples])
        alt = np.array([s.alt_m for s in samples])
        e, n, u = pymap3d.geodetic2enu(lat, lon, alt, *origin)
        return cls(sysid, np.array([s.t for s in samples]), np.stack([e, n, u], axis=1))

    def at(self, t: FloatArray) -> FloatArray:
        """Positions interpolated at instants ``t`` (inside the track's span)."""
        return np.stack([np.interp(t, self.t, self.enu[:, k]) for k in range(3)], axis=1)

    def airborne(self, min_up_m: float) -> Track:
        """The part of the track from the first sample at least ``min_up_m`` above its first."""
        if len(self.t) == 0:
            return self
        up = self.enu[:, 2] - self.enu[0, 2]
        k = int(np.argmax(up >= min_up_m)) if bool((up >= min_up_m).any()) else len(self.t)
        return Track(self.sysid, self.t[k:], self.enu[k:])


@dataclass(frozen=True)
class PairApproach:
    """The closest approach of two vehicles: distances at the instant of least 3-D distance."""

    a: int
    b: int
    distance_m: float
    horizontal_m: float
    vertical_m: float
    entries: int  # grid instants inside the danger volume (horizontal < r_u and vertical < band)


def closest_approaches(tracks: Sequence[Track], danger_radius_m: float,
                       vertical_band_m: float) -> list[PairApproach]:
    """Every pair's closest approach over the time both were airborne and heard."""
    out = []
    for ta, tb in itertools.combinations(tracks, 2):
        lo, hi = max(ta.t[0], tb.t[0]), min(ta.t[-1], tb.t[-1])
        if hi <= lo:
            continue
        grid = np.arange(lo, hi, GRID_S)
        pa, pb = ta.at(grid), tb.at(grid)
        d = pa - pb
        h = np.hypot(d[:, 0], d[:, 1])
        v = np.abs(d[:, 2])
        full = np.linalg.norm(d, axis=1)
        k = int(np.argmin(full))
        entries = int(np.count_nonzero((h < danger_radius_m) & (v < vertical_band_m)))
        out.append(PairApproach(ta.sysid, tb.sysid, float(full[k]), float(h[k]), float(v[k]), entries))
    return out


def circle_clearance(track: Track, center_en: tuple[float, float], radius_m: float) -> float:
    """Least horizontal distance outside a danger disk (negative: inside it)."""
    d = np.hypot(track.enu[:, 0] - center_en[0], track.enu[:, 1] - center_en[1])
    return float(d.min() - radius_m) if len(d) else float("inf")


def polygon_clearance(track: Track, ring_en: Sequence[tuple[float, float]]) -> tuple[float, int]:
    """(least distance outside the polygon, samples inside it) of the track."""
    poly = Polygon(ring_en)
    inside = 0
    best = float("inf")
    for e, n in track.enu[:, :2]:
        p = Point(float(e), float(n))
        if poly.contains(p):
            inside += 1
            best = min(best, -poly.exterior.distance(p))
        else:
            best = min(best, poly.distance(p))
    return best, inside


def waypoint_times(track: Track, points_en: Sequence[tuple[float, float]],
                   acceptance_m: float) -> list[float | None]:
    """For each waypoint in order, the first time after the previous one the track passed it."""
    out: list[float | None] = []
    t_from = -np.inf
    for e, n in points_en:
        d = np.hypot(track.enu[:, 0] - e, track.enu[:, 1] - n)
        hit = np.nonzero((d <= acceptance_m) & (track.t > t_from))[0]
        if len(hit) == 0:
            out.append(None)
            t_from = np.inf
            continue
        t_from = float(track.t[hit[0]])
        out.append(t_from)
    return out


def final_distance(track: Track, goal_en: tuple[float, float]) -> float:
    """Horizontal distance of the last sample from a goal."""
    e, n = track.enu[-1, :2]
    return float(np.hypot(e - goal_en[0], n - goal_en[1]))
