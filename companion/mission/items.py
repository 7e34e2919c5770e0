"""MISSION_ITEM_INT events -> our route points and fence dataclasses, once, at the edge.

A mission (type 0) becomes ``config.RoutePoint`` s (geodetic points, altitudes AMSL) and the
items the daemon cannot fly, by seq and command; a fence (type 1) becomes a
``config.GeometryConfig`` (inclusion zone and exclusion zones), as if it had been configured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion import mavlink as mc
from companion.config import (
    GeometryConfig,
    GeoPoint,
    Point,
    RoutePoint,
    WaypointAction,
    ZoneConfig,
)

# MAV_CMD values a companion flies (mavlink-facts.md, "Mission protocol").
NAV_WAYPOINT = 16
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178
FENCE_RETURN_POINT = 5000
FENCE_POLYGON_INCLUSION = 5001
FENCE_POLYGON_EXCLUSION = 5002
FENCE_CIRCLE_INCLUSION = 5003
FENCE_CIRCLE_EXCLUSION = 5004

# MAV_FRAME of a point: what its z means.
FRAME_GLOBAL = 0  # AMSL
FRAME_GLOBAL_RELATIVE_ALT = 3  # above home
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
AMSL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_INT)
RELATIVE_FRAMES = (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT)
MIN_POLYGON_VERTICES = 3


@dataclass(frozen=True)
class Unflyable:
    """A mission item the daemon does not fly: its seq, command and why."""

    seq: int
    command: int
    why: str

    def line(self) -> str:
        """One line for the log."""
        return f"item {self.seq} (command {self.command}): {self.why}"


@dataclass(frozen=True)
class MissionPlan:
    """A downloaded mission as a route (maybe empty) and the items left out."""

    points: tuple[RoutePoint, ...]
    unflyable: tuple[Unflyable, ...]


def _has_position(it: mc.MissionItem) -> bool:
    return not (it.lat_deg == 0.0 and it.lon_deg == 0.0)


def _point(it: mc.MissionItem, home_amsl_m: float) -> Point | str:
    """The item's point with its altitude AMSL, or why it has none we can use."""
    if it.frame in AMSL_FRAMES:
        alt = it.z_m
    elif it.frame in RELATIVE_FRAMES:
        if not math.isfinite(home_amsl_m):
            return "altitude above home, and home is not known yet"
        alt = home_amsl_m + it.z_m
    else:
        return f"frame {it.frame} is not a global frame"
    return Point(geo=GeoPoint(it.lat_deg, it.lon_deg, alt))


def mission_plan(items: list[mc.MissionItem], *, home_amsl_m: float, auto_takeoff: bool,
                 home_item: bool) -> MissionPlan:
    """Waypoints in order from a mission's items (``home_item``: item 0 is home, ArduPilot).

    NAV_WAYPOINT (param1 hold s, param2 acceptance m), NAV_LOITER_TIME (param1 s),
    DO_CHANGE_SPEED (param2 m/s, for the legs after it), NAV_LAND and NAV_RETURN_TO_LAUNCH
    (the route ends there, handed over to the autopilot); NAV_TAKEOFF is flown by
    auto_takeoff (left out otherwise). Everything else is unflyable.
    """
    pts: list[RoutePoint] = []
    bad: list[Unflyable] = []
    speed = math.nan
    for it in items:
        if home_item and it.seq == 0:
            continue
        c, p = it.command, it.params
        if c == DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0.0:
                speed = float(p[1])
            elif not (math.isfinite(p[1]) and p[1] == -1.0):  # -1: no change
                bad.append(Unflyable(it.seq, c, f"speed {p[1]} is not a positive number"))
            continue
        if c == NAV_TAKEOFF:
            if not auto_takeoff:
                bad.append(Unflyable(it.seq, c, "take-off needs [daemon] auto_takeoff"))
            continue
        if c in (NAV_LAND, NAV_RETURN_TO_LAUNCH):
            action: WaypointAction = "land" if c == NAV_LAND else "rtl"
            if c == NAV_LAND and _has_position(it):
                where = _point(it, home_amsl_m)
                if isinstance(where, str):
                    bad.append(Unflyable(it.seq, c, where))
                    break
            elif pts:
                where = pts[-1].point
            else:
                bad.append(Unflyable(it.seq, c, "no point before it to hand over at"))
                break
            pts.append(RoutePoint(where, 0.0, speed, math.nan, action, it.seq))
            break  # the autopilot flies the rest: items after it are never reached
        if c not in (NAV_WAYPOINT, NAV_LOITER_TIME):
            bad.append(Unflyable(it.seq, c, "command not supported"))
            continue
        if not _has_position(it):
            if c == NAV_LOITER_TIME and pts:  # loiter where the last waypoint was
                prev = pts[-1]
                pts[-1] = RoutePoint(prev.point, prev.hold_s + max(0.0, p[0]), prev.speed_mps,
                                     prev.acceptance_m, prev.action, prev.seq)
                continue
            bad.append(Unflyable(it.seq, c, "no position (lat = lon = 0)"))
            continue
        where = _point(it, home_amsl_m)
        if isinstance(where, str):
            bad.append(Unflyable(it.seq, c, where))
            continue
        hold = float(p[0]) if math.isfinite(p[0]) and p[0] > 0.0 else 0.0
        accept = float(p[1]) if c == NAV_WAYPOINT and math.isfinite(p[1]) and p[1] > 0.0 \
            else math.nan
        pts.append(RoutePoint(where, hold, speed, accept, "waypoint", it.seq))
    return MissionPlan(tuple(pts), tuple(bad))


def fence_geometry(items: list[mc.MissionItem]) -> tuple[GeometryConfig, tuple[Unflyable, ...]]:
    """The fence's zones: the first inclusion zone is the fence, every exclusion a zone.

    Polygon vertices come as consecutive items of one command whose param1 is the vertex
    count; a polygon cut short, a second inclusion zone or an unknown command is reported.
    """
    fence: ZoneConfig | None = None
    exclusions: list[ZoneConfig] = []
    bad: list[Unflyable] = []
    i = 0
    while i < len(items):
        it = items[i]
        c = it.command
        here = Point(geo=GeoPoint(it.lat_deg, it.lon_deg, 0.0))
        if c in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION):
            n = int(it.params[0]) if math.isfinite(it.params[0]) else 0
            group = items[i:i + n]
            if n < MIN_POLYGON_VERTICES or len(group) < n \
                    or any(g.command != c for g in group):
                bad.append(Unflyable(it.seq, c, f"polygon of {n} vertices is incomplete"))
                i += max(1, len(group))
                continue
            zone = ZoneConfig(polygon=tuple(Point(geo=GeoPoint(g.lat_deg, g.lon_deg, 0.0))
                                            for g in group), name=f"autopilot item {it.seq}")
            i += n
        elif c in (FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION):
            r = it.params[0]
            i += 1
            if not (math.isfinite(r) and r > 0.0):
                bad.append(Unflyable(it.seq, c, f"radius {r} is not a positive number"))
                continue
            zone = ZoneConfig(center=here, radius_m=float(r), name=f"autopilot item {it.seq}")
        elif c == FENCE_RETURN_POINT:
            i += 1
            continue  # where the autopilot goes on a breach: its business, not ours
        else:
            bad.append(Unflyable(it.seq, c, "not a fence item"))
            i += 1
            continue
        if c in (FENCE_POLYGON_INCLUSION, FENCE_CIRCLE_INCLUSION):
            if fence is None:
                fence = zone
            else:
                bad.append(Unflyable(it.seq, c, "a second inclusion zone (only one is kept)"))
        else:
            exclusions.append(zone)
    return GeometryConfig(fence=fence, exclusions=tuple(exclusions), fence_source="autopilot"), \
        tuple(bad)
