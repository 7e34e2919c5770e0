"""What the status surfaces show, read from the daemon's arrays outside the control tick.

``fleet_view(source, now)`` puts the fleet's snapshot (copies the fleet makes of its own
arrays) together with the planner's decisions and the geometry (no side effects, no work
inside the tick; ``source`` is the core's companion.ports.StatusSource); ``status_result``
is the control socket's ``status`` answer (one record per vehicle), ``map_snapshot`` the
live map's frame (columns per vehicle, so 1000 vehicles encode fast). Geometry the map
draws is a list per kind (``obstacles``, ``polygons``, ``fence``, ``routes``, ``traffic``):
a new kind is one more list.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from companion.config import Config
from companion.fleet import LinkState
from companion.geodesy import EnuFrame
from companion.ports import StatusSource
from companion.scenario import obstacles_of

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

LEG_SINGLE_GOAL = "1/1"  # a view built without route progress (tests)
RATE_SAMPLE_PERIOD_S = 1.0  # setpoint-rate samples are taken this often
RATE_SAMPLES = 3  # rates are over the last (RATE_SAMPLES - 1) sample periods
POS_DECIMALS = 2  # centimetres: enough for a map and a table
MAX_CLEARANCE_CANDIDATES = 16  # nearest obstacle centres checked per vehicle before brute force


@dataclass(frozen=True)
class FleetView:
    """Every configured vehicle at one moment (rows in slot order; NaN where not known)."""

    t_s: float
    ids: NDArray[np.int64]
    sysids: NDArray[np.int64]
    names: list[str]
    links: list[str]
    states: list[str]
    modes: list[str]
    armed: list[bool]
    arrived: list[bool]
    has_pos: BoolArray
    pos: FloatArray  # (N, 3) ENU m, the last fix
    vel: FloatArray  # (N, 3) ENU m/s
    geo: FloatArray  # (N, 3) lat deg, lon deg, alt m
    goals: FloatArray  # (N, 3) ENU m
    age_s: FloatArray  # age of the last fix (inf: none yet)
    yielding: BoolArray
    escaping: BoolArray
    setpoints: NDArray[np.int64]  # setpoints sent to each vehicle so far
    obstacles: list[dict[str, Any]]
    traffic: list[dict[str, Any]]  # swarm neighbours heard over MQTT, ADS-B aircraft
    polygons: list[dict[str, Any]]  # [{name, points}]: keep-out polygons and exclusion zones
    fence: list[dict[str, Any]]  # [{kind: "inclusion", points}]: the zone no vehicle may leave
    origin: dict[str, float] | None
    danger_radius_m: float
    warning_band_m: float
    obstacle_warning_band_m: float
    legs: list[str] = field(default_factory=list)  # "k/n" per row ("paused k/n" on hold)
    routes: list[dict[str, Any]] = field(default_factory=list)  # [{id, points, leg}]

    @property
    def live(self) -> BoolArray:
        """Rows with a position that is not lost (healthy or stale)."""
        lost = np.array([s == LinkState.LOST.value for s in self.states], dtype=bool)
        out: BoolArray = self.has_pos & ~lost
        return out


_obstacle_cache: list[Any] = []  # [config, frame, result]: obstacles change only on reload


def obstacle_geometry(cfg: Config, frame: EnuFrame | None
                      ) -> tuple[list[dict[str, Any]], FloatArray, FloatArray]:
    """The config's obstacles in ENU: as the map draws them, and centres (M, 2) and radii (M,)."""
    if _obstacle_cache and _obstacle_cache[0] is cfg and _obstacle_cache[1] is frame:
        cached: tuple[list[dict[str, Any]], FloatArray, FloatArray] = _obstacle_cache[2]
        return cached
    if frame is None or not cfg.obstacles:
        out: tuple[list[dict[str, Any]], FloatArray, FloatArray] = ([], np.zeros((0, 2)), np.zeros(0))
    else:
        obs = obstacles_of(cfg, frame)
        drawn = [{"name": o.name, "center": [round(float(c[0]), POS_DECIMALS),
                                             round(float(c[1]), POS_DECIMALS)],
                  "danger_radius_m": float(r)}
                 for o, c, r in zip(cfg.obstacles, obs.centers, obs.radii, strict=True)]
        out = (drawn, obs.centers, obs.radii)
    _obstacle_cache[:] = [cfg, frame, out]
    return out


FENCE_CIRCLE_POINTS = 64  # a circular fence drawn as this many vertices


def shape_geometry(source: StatusSource) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Polygons and the fence as the planner holds them (ENU metres), as the map draws them."""
    sh = source.shapes
    if sh is None:
        return [], []

    def pts(v: Any) -> list[list[float]]:
        return np.round(np.asarray(v, dtype=np.float64), POS_DECIMALS).tolist()  # type: ignore[no-any-return]

    names = list(sh.names) + [""] * len(sh.polygons)
    polygons = [{"name": names[k], "points": pts(v)} for k, v in enumerate(sh.polygons)]
    fence: list[dict[str, Any]] = []
    fz = sh.fence
    if fz is not None and fz.vertices is not None:
        fence.append({"kind": "inclusion", "points": pts(fz.vertices)})
    elif fz is not None and fz.center is not None:
        a = np.linspace(0.0, 2.0 * np.pi, FENCE_CIRCLE_POINTS, endpoint=False)
        ring = np.asarray(fz.center)[None, :] + fz.radius_m * np.stack([np.cos(a), np.sin(a)], 1)
        fence.append({"kind": "inclusion", "points": pts(ring)})
    return polygons, fence


def fleet_view(source: StatusSource, now: float) -> FleetView:
    """Every vehicle at ``now`` (s since start) as the status surfaces show it; reads, never writes."""
    f = source.fleet_snapshot(now)
    n = f.ids.shape[0]
    slot_of = {int(vid): k for k, vid in enumerate(f.ids.tolist())}

    def mask(vids: frozenset[int]) -> BoolArray:
        m = np.zeros(n, dtype=bool)
        m[[slot_of[v] for v in vids if v in slot_of]] = True
        return m

    obstacles = obstacle_geometry(source.cfg, f.frame)[0]
    traffic: list[dict[str, Any]] = []
    for sysid, pos3, online in source.neighbour_positions():
        p3 = np.asarray(pos3, dtype=np.float64).reshape(-1)
        traffic.append({"id": int(sysid), "label": f"swarm {sysid}", "online": online,
                        "e": round(float(p3[0]), POS_DECIMALS), "n": round(float(p3[1]), POS_DECIMALS),
                        "u": round(float(p3[2]), POS_DECIMALS)})
    polygons, fence = shape_geometry(source)
    tracker = source.traffic
    air = tracker.peek(now)
    for k in range(air.k):
        icao = int(air.icao[k])
        cs = tracker.callsign(icao)
        p3 = air.pos[k]
        traffic.append({"id": icao, "label": f"ADS-B {icao:06X}" + (f" {cs}" if cs else ""),
                        "online": True, "kind": "adsb",
                        "e": round(float(p3[0]), POS_DECIMALS), "n": round(float(p3[1]), POS_DECIMALS),
                        "u": None if math.isnan(p3[2]) else round(float(p3[2]), POS_DECIMALS),
                        "vel": [round(float(x), POS_DECIMALS) for x in air.vel[k]],
                        "protect_h_m": air.protect_h_m})
    origin = None
    if f.frame is not None:
        o = f.frame.origin
        origin = {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": o.alt_m}
    p = source.cfg.planner
    yielding, escaping = source.deciding()
    return FleetView(
        t_s=now, ids=f.ids, sysids=f.sysids, names=f.names, links=f.links, states=f.states,
        modes=f.modes, armed=f.armed, arrived=f.arrived, has_pos=f.has_pos, pos=f.pos,
        vel=f.vel, geo=f.geo, goals=f.goals, age_s=f.age_s, yielding=mask(yielding),
        escaping=mask(escaping), setpoints=source.setpoints_by_slot.copy(),
        obstacles=obstacles, traffic=traffic, polygons=polygons, fence=fence, origin=origin,
        danger_radius_m=p.danger_radius_m,
        warning_band_m=p.warning_band_m, obstacle_warning_band_m=p.obstacle_warning_band_m,
        legs=f.legs, routes=[{"id": vid, "points": np.round(pts, POS_DECIMALS).tolist(), "leg": leg}
                             for vid, pts, leg in f.routes],
    )


class SetpointRate:
    """Per-vehicle setpoint rate from counts sampled every RATE_SAMPLE_PERIOD_S."""

    def __init__(self) -> None:
        self._samples: deque[tuple[float, NDArray[np.int64]]] = deque(maxlen=RATE_SAMPLES)

    def sample(self, t_s: float, counts: NDArray[np.int64]) -> None:
        """Record the counts at ``t_s``."""
        self._samples.append((t_s, counts.copy()))

    def rates_hz(self, view: FleetView) -> FloatArray:
        """Setpoints per second to each vehicle over the last few seconds (0 before a sample)."""
        if not self._samples:
            return np.zeros(view.ids.shape[0])
        t0, c0 = self._samples[0]
        dt = view.t_s - t0
        if dt <= 0.0 or c0.shape != view.setpoints.shape:
            return np.zeros(view.ids.shape[0])
        out: FloatArray = (view.setpoints - c0) / dt
        return out


def _num(x: float, decimals: int = POS_DECIMALS) -> float | None:
    """A float for JSON: rounded; None where not finite (JSON has no NaN)."""
    return round(x, decimals) if math.isfinite(x) else None


def _ints(a: FloatArray, scale: float) -> list[int]:
    """A column for JSON as integers of 1/scale units (0 where not finite).

    Integers encode several times faster than floats, which matters for a 1000-vehicle frame
    built on the loop the control tick runs on; ``has_pos`` tells a real 0 from none.
    """
    out: list[int] = np.where(np.isfinite(a), np.round(a * scale), 0.0).astype(np.int64).tolist()
    return out


def goal_distance_m(view: FleetView) -> FloatArray:
    """Straight-line distance from each vehicle's last fix to its goal (NaN: no fix)."""
    out: FloatArray = np.linalg.norm(view.goals - view.pos, axis=1)
    return out


def status_result(view: FleetView, rates_hz: FloatArray, fleet: dict[str, Any]) -> dict[str, Any]:
    """The control socket's ``status`` answer: one record per vehicle and the fleet's counters."""
    dist = goal_distance_m(view)
    vehicles = []
    for j in range(view.ids.shape[0]):
        e, n, u = view.pos[j].tolist()
        lat, lon, alt = view.geo[j].tolist()
        vehicles.append({
            "id": int(view.ids[j]), "sysid": int(view.sysids[j]), "name": view.names[j],
            "link": view.links[j], "state": view.states[j], "mode": view.modes[j],
            "armed": view.armed[j],
            "leg": view.legs[j] if view.legs else LEG_SINGLE_GOAL,
            "goal_distance_m": _num(float(dist[j]), 1), "arrived": view.arrived[j],
            "yielding": bool(view.yielding[j]), "escaping": bool(view.escaping[j]),
            "data_age_s": _num(float(view.age_s[j]), 2), "setpoint_hz": round(float(rates_hz[j]), 1),
            "east_m": _num(e), "north_m": _num(n), "up_m": _num(u),
            "lat_deg": _num(lat, 7), "lon_deg": _num(lon, 7), "alt_m": _num(alt),
        })
    return {"t_s": round(view.t_s, 3), "vehicles": vehicles, "fleet": fleet}


def map_snapshot(view: FleetView) -> dict[str, Any]:
    """The live map's frame: vehicles as columns, geometry as lists (see the module doc).

    Vehicle columns are integers with their unit in the key (``east_cm``, ``lat_e7``: degrees
    times 1e7 as in GLOBAL_POSITION_INT, ``age_ms``); a row without ``has_pos`` has no position.
    Links are indices into ``links``.
    """
    dist = goal_distance_m(view)
    links = sorted(set(view.links))
    index = {name: k for k, name in enumerate(links)}
    return {
        "t_s": round(view.t_s, 3),
        "origin": view.origin,
        "radii": {"danger_m": view.danger_radius_m,
                  "warning_m": view.danger_radius_m + view.warning_band_m,
                  "obstacle_warning_band_m": view.obstacle_warning_band_m},
        "links": links,
        "vehicles": {
            "id": view.ids.tolist(), "sysid": view.sysids.tolist(), "name": view.names,
            "link": [index[name] for name in view.links], "state": view.states,
            "mode": view.modes, "armed": view.armed, "has_pos": view.has_pos.tolist(),
            "east_cm": _ints(view.pos[:, 0], 100.0), "north_cm": _ints(view.pos[:, 1], 100.0),
            "up_cm": _ints(view.pos[:, 2], 100.0),
            "lat_e7": _ints(view.geo[:, 0], 1e7), "lon_e7": _ints(view.geo[:, 1], 1e7),
            "goal_east_cm": _ints(view.goals[:, 0], 100.0),
            "goal_north_cm": _ints(view.goals[:, 1], 100.0),
            "goal_distance_cm": _ints(dist, 100.0), "age_ms": _ints(view.age_s, 1000.0),
            "yielding": view.yielding.tolist(), "escaping": view.escaping.tolist(),
            "arrived": view.arrived,
        },
        "obstacles": view.obstacles,
        "polygons": view.polygons,  # [{name, points: [[e, n], ...]}]: keep-out polygons, metres
        "fence": view.fence,  # [{kind: "inclusion" | "exclusion", points: [[e, n], ...]}]
        "routes": view.routes,  # [{id, points: [[e, n, u], ...], leg}]
        # [{id, label, online, e, n, u}]: swarm neighbours, and ADS-B aircraft (kind "adsb",
        # id the ICAO address, with vel [e, n, u] m/s and protect_h_m), metres
        "traffic": view.traffic,
    }


# --- Safety figures for the metrics ------------------------------------------------------------


def min_separation_m(pos2d: FloatArray) -> float:
    """Smallest horizontal distance between two of the given positions (inf: fewer than two)."""
    if pos2d.shape[0] < 2:
        return math.inf
    d, _ = cKDTree(pos2d).query(pos2d, k=2)
    return float(np.min(d[:, 1]))


def min_clearance_m(pos2d: FloatArray, centers: FloatArray, radii: FloatArray) -> float:
    """Smallest horizontal distance from a position to an obstacle's danger disk (inf: none).

    The nearest centres are checked first; a vehicle whose farthest candidate could still hide
    a larger obstacle that is nearer to its edge is checked against every obstacle.
    """
    if pos2d.shape[0] == 0 or centers.shape[0] == 0:
        return math.inf
    k = min(MAX_CLEARANCE_CANDIDATES, centers.shape[0])
    d, idx = cKDTree(centers).query(pos2d, k=k)
    d, idx = d.reshape(pos2d.shape[0], k), idx.reshape(pos2d.shape[0], k)
    best = np.min(d - radii[idx], axis=1)
    if k < centers.shape[0]:
        unsure = d[:, -1] - radii.max() < best
        for j in np.flatnonzero(unsure).tolist():
            best[j] = np.min(np.hypot(*(centers - pos2d[j]).T) - radii)
    return float(np.min(best))


class SafetyWindow:
    """The minimum separation and clearance over the last ``window_s`` of samples."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._samples: deque[tuple[float, float, float]] = deque()

    def add(self, t_s: float, separation_m: float, clearance_m: float) -> None:
        """One sample at ``t_s``; samples older than the window are dropped."""
        self._samples.append((t_s, separation_m, clearance_m))
        while self._samples and self._samples[0][0] < t_s - self.window_s:
            self._samples.popleft()

    def minimum(self) -> tuple[float, float]:
        """(separation, clearance) minima over the window (inf: no sample)."""
        if not self._samples:
            return math.inf, math.inf
        return (min(s[1] for s in self._samples), min(s[2] for s in self._samples))

    def sample(self, view: FleetView, centers: FloatArray, radii: FloatArray) -> None:
        """Add the separation and clearance of ``view``'s live vehicles."""
        p = view.pos[view.live, :2]
        self.add(view.t_s, min_separation_m(p), min_clearance_m(p, centers, radii))
