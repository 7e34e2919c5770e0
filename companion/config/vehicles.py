"""[[vehicle]] and routes: each vehicle's link, ids, start, goal or waypoints, and route files."""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from companion.config.points import Point, read_point
from companion.config.reader import Context, Lines, Reader
from companion.config.sim import FaultConfig, read_faults
from companion.errors import ConfigError, ConfigErrors
from companion.links import parse_connection_string

WaypointAction = Literal["waypoint", "land", "rtl"]
MissionSource = Literal["", "autopilot"]
UnsupportedItems = Literal["skip", "refuse"]


@dataclass(frozen=True)
class RoutePoint:
    """One waypoint: where, how long to hold there, speed on the way, when it counts as reached.

    ``speed_mps`` NaN: the planner's own speeds; ``acceptance_m`` NaN: the planner's
    arrival tolerance. ``action`` "land" / "rtl": on reaching it, hand the vehicle over to
    the autopilot's LAND / RTL (a mission's NAV_LAND, NAV_RETURN_TO_LAUNCH). ``seq``: the
    mission item it came from (-1: not from a mission).
    """

    point: Point
    hold_s: float = 0.0
    speed_mps: float = math.nan
    acceptance_m: float = math.nan
    action: WaypointAction = "waypoint"
    seq: int = -1


@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle: system id, its MAVLink link (as the daemon sees it), goal and start."""

    system_id: int
    goal: Point
    link: str = ""
    component_id: int = 1
    name: str = ""
    start: Point | None = None
    depart_after_s: float = 0.0  # held at its start this long (launch times differ in a swarm)
    signing_key_file: str = ""
    signing_required: bool = False
    faults: FaultConfig = field(default_factory=FaultConfig)
    route: tuple[RoutePoint, ...] = ()  # empty: the goal is a one-point route
    mission: MissionSource = ""  # "autopilot": fly the mission downloaded from the vehicle

    @property
    def goal_given(self) -> bool:
        """False for mission "autopilot" without a goal (``Point()``: hold until it comes)."""
        return self.goal.enu is not None or self.goal.geo is not None

    def route_points(self) -> tuple[RoutePoint, ...]:
        """The configured route, or the goal as its only point."""
        return self.route or (RoutePoint(self.goal),)


LINK_ID_STRIDE = 256  # vehicle id = stride * link index + system id (system ids are 8-bit)


def link_key(text: str) -> str:
    """A link string normalised (``udpin:0.0.0.0:14550`` form); the text itself if not valid."""
    if not text:
        return ""
    try:
        return str(parse_connection_string(text))
    except ValueError:
        return text


def read_vehicle(r: Reader) -> VehicleConfig | None:
    sysid = r.required_integer("system_id", lo=1, hi=255)
    goal = read_point(r.sub("goal"), horizontal=False)
    route, mission = _route_keys(r)
    goal_given = "goal" in r.table
    if route and goal_given:
        r.error("route", "give either goal or route, not both (goal is a one-point route)")
    elif route:
        goal = route[-1].point
    elif not goal_given and mission != "autopilot":
        r.error("goal", "is required (or give route, or mission = \"autopilot\")")
    elif not goal_given:
        goal = Point()  # held where it is until its mission is downloaded
    v = VehicleConfig(
        system_id=sysid or 0,
        goal=goal if goal is not None else Point(enu=(0.0, 0.0, 0.0)),
        link=r.string("link", ""),
        component_id=r.integer("component_id", 1, lo=1, hi=255),
        name=r.string("name", ""),
        start=read_point(r.sub("start"), horizontal=False),
        depart_after_s=r.number("depart_after_s", 0.0, lo=0.0, hi=86400.0),
        signing_key_file=r.string("signing_key_file", ""),
        signing_required=r.boolean("signing_required", False),
        faults=read_faults(r.sub("faults")),
        route=route,
        mission=mission,
    )
    if v.link:
        try:
            parse_connection_string(v.link)
        except ValueError as exc:
            r.error("link", str(exc))
    r.done()
    return v if sysid is not None and goal is not None else None


def route_point(r: Reader) -> RoutePoint | None:
    """One ``{east_m, north_m, up_m, hold_s, speed_mps, acceptance_m}`` (or lat/lon) table."""
    hold = r.number("hold_s", 0.0, lo=0.0, hi=86400.0)
    speed = r.number("speed_mps", math.nan, lo=0.0, lo_open=True, hi=100.0) \
        if "speed_mps" in r.table else math.nan
    accept = r.number("acceptance_m", math.nan, lo=0.0, lo_open=True, hi=10000.0) \
        if "acceptance_m" in r.table else math.nan
    pt = read_point(r, horizontal=False)
    return RoutePoint(pt, hold, speed, accept) if pt is not None else None


def _route_keys(r: Reader) -> tuple[tuple[RoutePoint, ...], MissionSource]:
    """A vehicle's ``route`` (array of point tables) and ``mission`` keys."""
    mission: MissionSource = r.choice("mission", "", ("", "autopilot"))
    pts = [p for p in (route_point(t) for t in r.tables("route")) if p is not None]
    if "route" in r.table and isinstance(r.table["route"], list) and not r.table["route"]:
        r.error("route", "expected at least one point")
    if pts and mission == "autopilot":
        r.error("route", 'give either route or mission = "autopilot", not both')
    return tuple(pts), mission


def parse_route_points(points: Any, file: str = "<route>",
                       text: str = "") -> tuple[RoutePoint, ...]:
    """A route given as a list of point tables (a route file's ``route``, a command's points).

    Raises ConfigErrors (one line per problem, with the line in ``text`` when given).
    """
    ctx = Context(file, text)
    r = Reader(ctx, {"route": points}, "")
    pts = [p for p in (route_point(t) for t in r.tables("route")) if p is not None]
    if (not isinstance(points, list) or not points) and not ctx.errors:
        ctx.error("route", "expected at least one point")
    if ctx.errors:
        raise ConfigErrors(ctx.errors)
    return tuple(pts)


def load_route_file(path: str | Path) -> list[Any]:
    """A route file (TOML: ``route = [{...}]`` or ``[[route]]`` tables): its points, checked."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except OSError as exc:
        raise ConfigErrors([ConfigError(str(p), "", f"cannot read: {exc.strerror}")]) from None
    except UnicodeDecodeError:
        raise ConfigErrors([ConfigError(str(p), "", "not UTF-8 text")]) from None
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ConfigErrors([ConfigError(str(p), "", f"not valid TOML: {exc}",
                                        int(m.group(1)) if m else None)]) from None
    unknown = sorted(set(data) - {"route"})
    if unknown:
        raise ConfigErrors([ConfigError(str(p), unknown[0], "unknown key (a route file has "
                                        "only route)", Lines(text).line(unknown[0]))])
    points = data.get("route")
    parse_route_points(points, str(p), text)
    assert isinstance(points, list)
    return points
