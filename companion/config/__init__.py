"""TOML config, validated once at start into frozen dataclasses (units in the key names).

One module per section (planner, vehicles and routes, geometry, daemon, swarm, status, stub and
sim) beside the reader and its error reporting (reader) and the whole file (document); every
public name is importable from here.
"""

from __future__ import annotations

from companion.config.daemon import ArrivalAction, DaemonConfig, SetpointMask
from companion.config.document import Config, load_config, load_swarm_section, parse_config
from companion.config.geometry import GeometryConfig, ObstacleConfig, PolygonConfig, ZoneConfig, point_problem
from companion.config.planner import (
    ObstacleForm,
    PlannerConfig,
    TrafficAction,
    TrafficConfig,
    UavRepulsionForm,
    YieldRule,
)
from companion.config.points import Point
from companion.config.sim import (
    ARDUPILOT_STREAMS,
    PX4_STREAMS,
    AdsbSimConfig,
    AutopilotKind,
    FaultConfig,
    SimConfig,
    StubConfig,
    TrafficAircraftConfig,
)
from companion.config.status import StatusConfig
from companion.config.swarm import SwarmConfig, is_loopback, min_cell_size_m
from companion.config.vehicles import (
    LINK_ID_STRIDE,
    MissionSource,
    RoutePoint,
    UnsupportedItems,
    VehicleConfig,
    WaypointAction,
    link_key,
    load_route_file,
    parse_route_points,
    route_point,
)
from companion.geodesy import GeoPoint

__all__ = [
    "ARDUPILOT_STREAMS",
    "LINK_ID_STRIDE",
    "PX4_STREAMS",
    "AdsbSimConfig",
    "ArrivalAction",
    "AutopilotKind",
    "Config",
    "DaemonConfig",
    "FaultConfig",
    "GeoPoint",
    "GeometryConfig",
    "MissionSource",
    "ObstacleConfig",
    "ObstacleForm",
    "PlannerConfig",
    "Point",
    "PolygonConfig",
    "RoutePoint",
    "SetpointMask",
    "SimConfig",
    "StatusConfig",
    "StubConfig",
    "SwarmConfig",
    "TrafficAction",
    "TrafficAircraftConfig",
    "TrafficConfig",
    "UavRepulsionForm",
    "UnsupportedItems",
    "VehicleConfig",
    "WaypointAction",
    "YieldRule",
    "ZoneConfig",
    "is_loopback",
    "link_key",
    "load_config",
    "load_route_file",
    "load_swarm_section",
    "min_cell_size_m",
    "parse_config",
    "parse_route_points",
    "point_problem",
    "route_point"
]
