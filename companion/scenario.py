"""Resolve a Config's points into ENU arrays in one origin (the planner's and the stub's view)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import Config, GeoPoint, Point
from companion.geodesy import EnuFrame
from companion.geometry.shapes import Fence, Shapes
from companion.planner import Obstacles

FloatArray = NDArray[np.float64]

# ArduPilot SITL's default home (CMAC, Canberra): used when nothing else fixes the origin.
DEFAULT_HOME = GeoPoint(-35.363261, 149.165230, 584.0)


@dataclass(frozen=True)
class Scenario:
    """Vehicles (rows ordered as in the config), starts, goals and obstacles in ENU metres."""

    origin: GeoPoint
    ids: NDArray[np.int64]
    starts: FloatArray  # (N, 3); NaN rows where a vehicle has no start
    goals: FloatArray  # (N, 3)
    obstacles: Obstacles
    obstacle_names: tuple[str, ...]
    depart_s: FloatArray  # (N,) launch delay of each vehicle
    shapes: Shapes = field(default_factory=Shapes)  # polygons, polygon exclusions, the fence
    # `[[traffic]]`: ICAO addresses (K,), starts (K, 3) ENU m and constant velocities (K, 3).
    traffic_icao: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    traffic_starts: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    traffic_vel: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    traffic_callsigns: tuple[str, ...] = ()


def resolve_point(p: Point, frame: EnuFrame) -> FloatArray:
    """Return the ENU (3,) of a Point given in ENU or as lat/lon/alt."""
    if p.enu is not None:
        return np.array(p.enu, dtype=np.float64)
    assert p.geo is not None
    return frame.point(p.geo)


def origin_of(cfg: Config, fallback: GeoPoint | None = None) -> GeoPoint:
    """The configured origin, else the stub's home, else ``fallback`` or DEFAULT_HOME."""
    return cfg.origin or cfg.stub.home or fallback or DEFAULT_HOME


def obstacles_of(cfg: Config, frame: EnuFrame) -> Obstacles:
    """The config's circular obstacles in ENU, then its circular exclusion zones."""
    circles = [(o.center, o.danger_radius_m) for o in cfg.obstacles]
    circles += [(z.center, z.radius_m) for z in cfg.geometry.exclusions if z.center is not None]
    if not circles:
        return Obstacles.none()
    centers = np.array([resolve_point(c, frame)[:2] for c, _ in circles])
    radii = np.array([r for _, r in circles])
    return Obstacles(centers, radii)


def obstacle_names_of(cfg: Config) -> tuple[str, ...]:
    """Names of obstacles_of's rows: given names, else o1, o2, ... and x1, x2, ... (exclusions)."""
    names = [o.name or f"o{i + 1}" for i, o in enumerate(cfg.obstacles)]
    names += [z.name or f"x{j + 1}" for j, z in enumerate(cfg.geometry.exclusions)
              if z.center is not None]
    return tuple(names)


def shapes_of(cfg: Config, frame: EnuFrame) -> Shapes:
    """Polygon obstacles, polygon exclusion zones and the fence in ENU."""
    g = cfg.geometry
    if g.empty:
        return Shapes()

    def ring(pts: tuple[Point, ...]) -> FloatArray:
        return np.array([resolve_point(v, frame)[:2] for v in pts], dtype=np.float64)

    polys = [ring(pc.vertices) for pc in g.polygons]
    names = [pc.name or f"p{i + 1}" for i, pc in enumerate(g.polygons)]
    for j, z in enumerate(g.exclusions):
        if z.polygon:
            polys.append(ring(z.polygon))
            names.append(z.name or f"x{j + 1}")
    fence = None
    if g.fence is not None and g.fence.polygon:
        fence = Fence(vertices=ring(g.fence.polygon))
    elif g.fence is not None and g.fence.center is not None:
        fence = Fence(center=resolve_point(g.fence.center, frame)[:2], radius_m=g.fence.radius_m)
    return Shapes(tuple(polys), fence, tuple(names))


def goals_of(cfg: Config, frame: EnuFrame) -> FloatArray:
    """Goals (N, 3) ENU, rows in config order."""
    return np.array([resolve_point(v.goal, frame) if v.goal_given else np.full(3, np.nan)
                     for v in cfg.vehicles], dtype=np.float64)


def scenario_of(cfg: Config, origin: GeoPoint | None = None) -> Scenario:
    """Resolve every point of ``cfg`` in ``origin`` (default: origin_of(cfg))."""
    o = origin or origin_of(cfg)
    frame = EnuFrame(o)
    starts = np.array(
        [
            resolve_point(v.start, frame) if v.start is not None else np.full(3, np.nan)
            for v in cfg.vehicles
        ],
        dtype=np.float64,
    ).reshape(-1, 3)
    return Scenario(
        origin=o,
        ids=np.array([v.system_id for v in cfg.vehicles], dtype=np.int64),
        starts=starts,
        goals=goals_of(cfg, frame).reshape(-1, 3),
        obstacles=obstacles_of(cfg, frame),
        obstacle_names=obstacle_names_of(cfg),
        depart_s=np.array([v.depart_after_s for v in cfg.vehicles], dtype=np.float64),
        shapes=shapes_of(cfg, frame),
        traffic_icao=np.array([a.icao for a in cfg.traffic], dtype=np.int64),
        traffic_starts=np.array([resolve_point(a.start, frame) for a in cfg.traffic],
                                dtype=np.float64).reshape(-1, 3),
        traffic_vel=np.array([a.velocity_enu_mps for a in cfg.traffic],
                             dtype=np.float64).reshape(-1, 3),
        traffic_callsigns=tuple(a.callsign for a in cfg.traffic),
    )


def shapes_meta(shapes: Shapes) -> dict[str, Any]:
    """The flight log meta's ``polygons`` and ``fence`` (docs/flight-log.md)."""
    fence: dict[str, Any] | None = None
    f = shapes.fence
    if f is not None and f.vertices is not None:
        fence = {"polygon": np.asarray(f.vertices).tolist()}
    elif f is not None and f.center is not None:
        fence = {"center": np.asarray(f.center).tolist(), "radius_m": f.radius_m}
    return {
        "polygons": [{"name": n, "polygon": np.asarray(v).tolist()}
                     for n, v in zip(shapes.names, shapes.polygons, strict=True)],
        "fence": fence,
    }


def shapes_from_meta(meta: dict[str, Any]) -> Shapes:
    """The inverse of shapes_meta (older logs without the keys: no shapes)."""
    polys = tuple(np.asarray(p["polygon"], dtype=np.float64).reshape(-1, 2)
                  for p in meta.get("polygons") or [])
    names = tuple(str(p.get("name", "")) for p in meta.get("polygons") or [])
    f = meta.get("fence")
    fence = None
    if f and "polygon" in f:
        fence = Fence(vertices=np.asarray(f["polygon"], dtype=np.float64).reshape(-1, 2))
    elif f and "center" in f:
        fence = Fence(center=np.asarray(f["center"], dtype=np.float64), radius_m=float(f["radius_m"]))
    return Shapes(polys, fence, names)
