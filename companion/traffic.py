"""Manned traffic: ADS-B reports in, predicted tracks out (sans-IO, time passed in).

Every vehicle with an ADS-B receiver forwards what it hears (ADSB_VEHICLE); the same aircraft
heard on several links is one aircraft, keyed by its ICAO address. An aircraft is a
non-cooperative moving obstacle: it never yields and Algorithm 1 does not apply to it. Its
predicted track runs from where it is now (the last report dead-reckoned to now) along its
velocity for the look-ahead time; the planner keeps every UAV out of the protection volume
around that track (docs/apf-spec.md, "Manned traffic").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import TrafficAircraftConfig, TrafficConfig
from companion.mavlink import (
    ADSB_FLAGS_VALID_ALTITUDE,
    ADSB_FLAGS_VALID_COORDS,
    ADSB_FLAGS_VALID_HEADING,
    ADSB_FLAGS_VALID_VELOCITY,
    AdsbVehicle,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_EPS = 1e-9
ADSB_ALL_VALID = (ADSB_FLAGS_VALID_COORDS | ADSB_FLAGS_VALID_ALTITUDE | ADSB_FLAGS_VALID_HEADING
                  | ADSB_FLAGS_VALID_VELOCITY)


@dataclass(frozen=True)
class TrafficTracks:
    """Predicted tracks of K aircraft: now at ``pos`` (K, 3) ENU m, flying ``vel`` (K, 3) m/s.

    The protection volume of aircraft k is every point within ``protect_h_m`` horizontally and
    ``protect_v_m`` vertically of its position at some time in [0, horizon_s].
    """

    icao: IntArray
    pos: FloatArray
    vel: FloatArray
    horizon_s: float
    protect_h_m: float
    protect_v_m: float

    @staticmethod
    def none(cfg: TrafficConfig | None = None) -> TrafficTracks:
        """No aircraft."""
        c = cfg or TrafficConfig()
        return TrafficTracks(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)),
                             c.lookahead_s, c.protect_horizontal_m, c.protect_vertical_m)

    @property
    def k(self) -> int:
        """Number of aircraft."""
        return int(self.icao.shape[0])


def tracks_of(cfg: TrafficConfig, icao: IntArray, pos: FloatArray, vel: FloatArray) -> TrafficTracks:
    """Tracks with ``cfg``'s look-ahead and protection distances."""
    return TrafficTracks(np.asarray(icao, dtype=np.int64), np.asarray(pos, dtype=np.float64).reshape(-1, 3),
                         np.asarray(vel, dtype=np.float64).reshape(-1, 3), cfg.lookahead_s,
                         cfg.protect_horizontal_m, cfg.protect_vertical_m)


def segment_clearance(
    p: FloatArray, a: FloatArray, ab: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Horizontal distance of points p (M, 2) from segments a + s ab, s in [0, 1] (M, 2 each).

    Returns the distance, the unit from the nearest segment point to p (the track's normal,
    or along the track at its ends) and the parameter s of the nearest point.
    """
    L2 = ab[:, 0] * ab[:, 0] + ab[:, 1] * ab[:, 1]
    ap = p - a
    s = np.where(L2 > _EPS, (ap[:, 0] * ab[:, 0] + ap[:, 1] * ab[:, 1]) / np.maximum(L2, _EPS), 0.0)
    s = np.minimum(np.maximum(s, 0.0), 1.0)
    away = ap - ab * s[:, None]
    d = np.hypot(away[:, 0], away[:, 1])
    unit = away / np.maximum(d, _EPS)[:, None]
    # On the track itself: step off to its right (as the rules of the air), or east if static.
    on = d < 1e-6
    if on.any():
        right = np.stack([ab[on, 1], -ab[on, 0]], axis=-1)
        nr = np.hypot(right[:, 0], right[:, 1])
        unit[on] = np.where((nr > _EPS)[:, None], right / np.maximum(nr, _EPS)[:, None],
                            np.array([1.0, 0.0]))
    return d, unit, s


def vertical_gap(z: FloatArray, z0: FloatArray, dz: FloatArray) -> FloatArray:
    """Vertical distance of heights z from the spans [z0, z0 + dz] (0 inside the span)."""
    lo = np.minimum(z0, z0 + dz)
    hi = np.maximum(z0, z0 + dz)
    out: FloatArray = np.maximum(np.maximum(lo - z, z - hi), 0.0)
    return out


@dataclass(frozen=True)
class Approach:
    """A UAV's closest predicted approach to an aircraft within the look-ahead."""

    icao: int
    vid: int
    t_s: float  # seconds from now
    horizontal_m: float
    vertical_m: float


def closest_approach(tracks: TrafficTracks, ids: IntArray, pos: FloatArray,
                     vel: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Closest predicted approach of every aircraft (rows) to every UAV (columns), both flying
    on at constant velocity within the look-ahead: its time, horizontal and vertical miss (K, N).

    The time is that of the horizontal closest approach; the vertical miss is taken then.
    """
    rel = pos[None, :, :] - tracks.pos[:, None, :]
    dv = vel[None, :, :] - tracks.vel[:, None, :]
    vv = dv[..., 0] ** 2 + dv[..., 1] ** 2
    t = np.where(vv > _EPS, -(rel[..., 0] * dv[..., 0] + rel[..., 1] * dv[..., 1])
                 / np.maximum(vv, _EPS), 0.0)
    t = np.minimum(np.maximum(t, 0.0), tracks.horizon_s)
    miss = rel + dv * t[..., None]
    return t, np.hypot(miss[..., 0], miss[..., 1]), np.abs(miss[..., 2])


@dataclass
class _Aircraft:
    """What we know of one aircraft: its latest report, when it was heard, on which link."""

    report: AdsbVehicle
    pos: FloatArray  # ENU at contact time
    vel: FloatArray  # ENU m/s (zero when the report's heading or velocity is invalid)
    contact_s: float  # receive time minus tslc: when some receiver last heard it
    links: set[str]  # every link it was heard on
    source: str  # the link of the report kept


class TrafficTracker:
    """ADS-B reports from every link, deduplicated by ICAO address; tracks at a given time.

    ``report`` takes one decoded ADSB_VEHICLE with its ENU position (the caller owns the
    frame); ``tracks(now)`` predicts every live aircraft. An aircraft is dropped when its
    newest contact is older than ``timeout_s`` (tslc counts: a receiver that has not heard it
    for a while says so).
    """

    def __init__(self, cfg: TrafficConfig) -> None:
        self.cfg = cfg
        self._by_icao: dict[int, _Aircraft] = {}
        self._threats: set[int] = set()  # ICAO addresses already logged as threats
        self.reports = 0
        self.duplicates = 0  # reports of an aircraft already heard more recently elsewhere

    def report(self, ev: AdsbVehicle, enu: FloatArray, now: float, link: str = "") -> bool:
        """One ADSB_VEHICLE received at ``now`` (s); ``enu`` is its position in our frame.

        Returns False for a duplicate: a report no newer than what another vehicle (or link)
        already gave. A report without a valid altitude keeps the previous report's height,
        else its height is unknown (NaN): the planner then treats it as at every height.
        """
        self.reports += 1
        contact = now - float(ev.tslc_s)
        if ev.heading_rad is not None and ev.speed_h_mps is not None:
            vel = np.array([ev.speed_h_mps * math.sin(ev.heading_rad),
                            ev.speed_h_mps * math.cos(ev.heading_rad),
                            ev.climb_mps or 0.0])
        else:
            vel = np.array([0.0, 0.0, ev.climb_mps or 0.0])
        pos = np.asarray(enu, dtype=np.float64).reshape(3).copy()
        old = self._by_icao.get(ev.icao)
        if old is not None:
            old.links.add(link)
            same_source = (old.report.sysid, old.source) == (ev.sysid, link)
            if contact < old.contact_s or (contact == old.contact_s and not same_source):
                self.duplicates += 1  # the same hearing relayed by another vehicle
                return False
            if ev.alt_m is None:
                # Keep the last known height, moved on by the last known climb.
                pos[2] = old.pos[2] + old.vel[2] * (contact - old.contact_s)
        elif ev.alt_m is None:
            pos[2] = math.nan
        self._by_icao[ev.icao] = _Aircraft(ev, pos, vel, contact,
                                           old.links if old is not None else {link}, link)
        return True

    def expire(self, now: float) -> list[int]:
        """Forget aircraft not heard for ``timeout_s``; return their ICAO addresses."""
        gone = [k for k, a in self._by_icao.items() if now - a.contact_s > self.cfg.timeout_s]
        for k in gone:
            del self._by_icao[k]
            self._threats.discard(k)
        return gone

    def tracks(self, now: float) -> TrafficTracks:
        """Every live aircraft dead-reckoned to ``now`` (stale ones are expired first)."""
        self.expire(now)
        return self.peek(now)

    def peek(self, now: float) -> TrafficTracks:
        """As ``tracks`` but without forgetting anything (readers beside the tick)."""
        ac = [a for a in self._by_icao.values() if now - a.contact_s <= self.cfg.timeout_s]
        if not ac:
            return TrafficTracks.none(self.cfg)
        icao = np.array([a.report.icao for a in ac], dtype=np.int64)
        age = np.array([max(now - a.contact_s, 0.0) for a in ac])
        vel = np.array([a.vel for a in ac])
        pos = np.array([a.pos for a in ac]) + vel * age[:, None]
        return tracks_of(self.cfg, icao, pos, vel)

    def new_threats(self, tracks: TrafficTracks, ids: IntArray, pos: FloatArray,
                    vel: FloatArray) -> list[Approach]:
        """The closest approach of each aircraft that threatens a UAV for the first time.

        A threat is a predicted approach inside the protection volume within the look-ahead
        (UAVs ``ids`` at ``pos`` flying ``vel``, ENU); each aircraft is reported once for as
        long as it is tracked.
        """
        out: list[Approach] = []
        if not tracks.k or not ids.size:
            return out
        fresh = np.array([int(i) not in self._threats for i in tracks.icao], dtype=bool)
        if not fresh.any():
            return out
        t, h, v = closest_approach(tracks, ids, pos, vel)
        # An aircraft of unknown height (NaN) is at every height.
        hit = (h < self.cfg.protect_horizontal_m) & ~(v >= self.cfg.protect_vertical_m)
        for k in np.nonzero(fresh & hit.any(axis=1))[0]:
            j = int(np.argmin(np.where(hit[k], h[k], np.inf)))
            icao = int(tracks.icao[k])
            self._threats.add(icao)
            out.append(Approach(icao, int(ids[j]), float(t[k, j]), float(h[k, j]),
                                float(v[k, j])))
        return out

    def callsign(self, icao: int) -> str:
        """The callsign last reported for ``icao`` ('' if none or unknown)."""
        a = self._by_icao.get(icao)
        return a.report.callsign if a is not None else ""

    def snapshot(self) -> list[dict[str, object]]:
        """Every live aircraft as last reported (for the flight log and the live map)."""
        out: list[dict[str, object]] = []
        for a in self._by_icao.values():
            r = a.report
            out.append({"icao": r.icao, "callsign": r.callsign,
                        "enu": [round(float(x), 2) for x in a.pos],
                        "vel": [round(float(x), 2) for x in a.vel],
                        "contact_s": round(a.contact_s, 3), "links": sorted(a.links)})
        return out

    def __len__(self) -> int:
        return len(self._by_icao)


def scripted_tracks(cfg: TrafficConfig, aircraft: tuple[TrafficAircraftConfig, ...],
                    starts_enu: FloatArray, t_s: float) -> TrafficTracks:
    """The `[[traffic]]` aircraft at time ``t_s`` (constant velocity from ``starts_enu``)."""
    if not aircraft:
        return TrafficTracks.none(cfg)
    vel = np.array([a.velocity_enu_mps for a in aircraft], dtype=np.float64)
    icao = np.array([a.icao for a in aircraft], dtype=np.int64)
    return tracks_of(cfg, icao, starts_enu + vel * t_s, vel)


def report_of(icao: int, vel: FloatArray, alt_m: float, callsign: str = "",
              sysid: int = 0) -> AdsbVehicle:
    """The ADSB_VEHICLE a receiver would decode for an aircraft flying ``vel`` (ENU m/s).

    Latitude and longitude are left to the caller (``TrafficTracker.report`` takes ENU);
    heading and speeds are what the wire carries (course over ground, horizontal speed, climb).
    """
    speed = float(math.hypot(vel[0], vel[1]))
    hdg = math.atan2(float(vel[0]), float(vel[1])) % (2.0 * math.pi)
    return AdsbVehicle(sysid, 1, icao, None, None, alt_m, hdg, speed, float(vel[2]), callsign,
                       0, 0, ADSB_ALL_VALID, 0)
