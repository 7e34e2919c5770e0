"""Resolve a Config's points into ENU arrays in one origin (the planner's and the stub's view)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import Config, GeoPoint, Point
from companion.geodesy import EnuFrame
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
    """The config's obstacles in ENU."""
    if not cfg.obstacles:
        return Obstacles.none()
    centers = np.array([resolve_point(o.center, frame)[:2] for o in cfg.obstacles])
    radii = np.array([o.danger_radius_m for o in cfg.obstacles])
    return Obstacles(centers, radii)


def goals_of(cfg: Config, frame: EnuFrame) -> FloatArray:
    """Goals (N, 3) ENU, rows in config order."""
    return np.array([resolve_point(v.goal, frame) for v in cfg.vehicles], dtype=np.float64)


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
        obstacle_names=tuple(o.name or f"o{i + 1}" for i, o in enumerate(cfg.obstacles)),
        depart_s=np.array([v.depart_after_s for v in cfg.vehicles], dtype=np.float64),
    )
