"""Re-tasking while flying: the control socket's goto, route, hold and resume commands.

Each handler takes the request's arguments, checks everything first (a known vehicle, points
that are not inside an obstacle or outside the fence, a known origin) and only then changes
the vehicle's route; a refused command changes nothing. Handlers run on the daemon's loop
between ticks, so the next tick flies the new target.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from companion.config import Point, RoutePoint, parse_route_points
from companion.control import Handler, Refused
from companion.errors import ConfigErrors
from companion.fleet import Vehicle
from companion.ports import RetaskPort

POINT_KEYS = ("east_m", "north_m", "up_m", "lat_deg", "lon_deg", "alt_m")


def _vehicle(core: RetaskPort, args: Mapping[str, Any]) -> Vehicle:
    """The vehicle a request names (its id, else its system id); Refused if none."""
    raw = args.get("vehicle")
    if not isinstance(raw, int) or isinstance(raw, bool):
        raise Refused('"vehicle" must be a vehicle id (an integer)')
    v = core.find_vehicle(raw)
    if v is None:
        known = ", ".join(str(k) for k in core.vehicle_ids())
        raise Refused(f"unknown vehicle {raw} (known: {known})")
    return v


def _points(core: RetaskPort, raw: Any) -> tuple[RoutePoint, ...]:
    """Route points from the request, checked against the geometry flown now."""
    try:
        pts = parse_route_points(raw, "request")
    except ConfigErrors as exc:
        first = exc.errors[0]
        raise Refused(f"{first.key}: {first.message}") from None
    why = core.target_problems(pts)
    if why is None:
        raise Refused("no origin yet (no vehicle has reported a position)")
    if why:
        raise Refused(f"refused: {why[0]}")
    return pts


def _xyz(p: Any) -> list[float]:
    """ENU metres to one decimal, as answers and events show them (no "-0.0")."""
    return [round(float(x), 1) + 0.0 for x in p]


def _where(core: RetaskPort, p: Point) -> list[float]:
    return _xyz(core.resolve(p))


def retask_handlers(core: RetaskPort) -> dict[str, Handler]:
    """goto, route, hold and resume for the control socket."""

    def goto(args: Mapping[str, Any]) -> str:
        v = _vehicle(core, args)
        point = {k: args[k] for k in POINT_KEYS if k in args}
        if "hold_s" in args:
            point["hold_s"] = args["hold_s"]
        pts = _points(core, [point])
        core.set_route(v, pts, "goto")
        core.record_event(v.vid, "retask", f"goto {_where(core, pts[0].point)}")
        return f"{core.label(v.vid)}: goal {_where(core, pts[0].point)} (leg 1/1)"

    def route(args: Mapping[str, Any]) -> str:
        v = _vehicle(core, args)
        pts = _points(core, args.get("points"))
        core.set_route(v, pts, "route")
        core.record_event(v.vid, "retask", f"route of {len(pts)} points")
        return f"{core.label(v.vid)}: route of {len(pts)} points (leg 1/{len(pts)})"

    def hold(args: Mapping[str, Any]) -> str:
        v = _vehicle(core, args)
        here = core.hold(v)
        if here is None:
            raise Refused(f"{core.label(v.vid)} has no position yet")
        core.record_event(v.vid, "retask", f"hold at {_xyz(here)}")
        return f"{core.label(v.vid)}: holding at {_xyz(here)} " \
            f"(resume continues leg {core.leg_text(v)})"

    def resume(args: Mapping[str, Any]) -> str:
        vs = [_vehicle(core, args)] if "vehicle" in args else core.paused_vehicles()
        if not vs:
            raise Refused("no vehicle is on hold")
        for v in vs:
            if not core.is_paused(v):
                raise Refused(f"{core.label(v.vid)} is not on hold")
        for v in vs:
            core.resume(v)
            core.record_event(v.vid, "retask", f"resume leg {core.leg_text(v)}")
        return "resumed " + ", ".join(f"{core.label(v.vid)} (leg {core.leg_text(v)})" for v in vs)

    return {"goto": goto, "route": route, "hold": hold, "resume": resume}
