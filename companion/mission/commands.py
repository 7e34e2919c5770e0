"""Re-tasking while flying: the control socket's goto, route, hold and resume commands.

Each handler takes the request's arguments, checks everything first (a known vehicle, points
that are not inside an obstacle or outside the fence, a known origin) and only then changes
the vehicle's route; a refused command changes nothing. Handlers run on the daemon's loop
between ticks, so the next tick flies the new target.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from companion.config import Point, RoutePoint, parse_route_points
from companion.control import Handler, Refused
from companion.errors import ConfigErrors
from companion.fleet import Vehicle
from companion.mission.service import target_problems

if TYPE_CHECKING:
    from companion.daemon import DaemonCore

POINT_KEYS = ("east_m", "north_m", "up_m", "lat_deg", "lon_deg", "alt_m")


def _vehicle(core: DaemonCore, args: Mapping[str, Any]) -> Vehicle:
    """The vehicle a request names (its id, else its system id); Refused if none."""
    raw = args.get("vehicle")
    if not isinstance(raw, int) or isinstance(raw, bool):
        raise Refused('"vehicle" must be a vehicle id (an integer)')
    f = core.fleet
    v = f.vehicles.get(raw) or f.find(None, raw)
    if v is None:
        known = ", ".join(str(k) for k in sorted(f.vehicles))
        raise Refused(f"unknown vehicle {raw} (known: {known})")
    return v


def _points(core: DaemonCore, raw: Any) -> tuple[RoutePoint, ...]:
    """Route points from the request, checked against the geometry flown now."""
    try:
        pts = parse_route_points(raw, "request")
    except ConfigErrors as exc:
        first = exc.errors[0]
        raise Refused(f"{first.key}: {first.message}") from None
    frame = core.fleet.frame
    if frame is None:
        raise Refused("no origin yet (no vehicle has reported a position)")
    why = target_problems(core.cfg, frame, pts)
    if why:
        raise Refused(f"refused: {why[0]}")
    return pts


def _xyz(p: Any) -> list[float]:
    """ENU metres to one decimal, as answers and events show them (no "-0.0")."""
    return [round(float(x), 1) + 0.0 for x in p]


def _where(core: DaemonCore, p: Point) -> list[float]:
    from companion.scenario import resolve_point

    assert core.fleet.frame is not None
    return _xyz(resolve_point(p, core.fleet.frame))


def retask_handlers(core: DaemonCore) -> dict[str, Handler]:
    """goto, route, hold and resume for the control socket."""

    def goto(args: Mapping[str, Any]) -> str:
        v = _vehicle(core, args)
        point = {k: args[k] for k in POINT_KEYS if k in args}
        if "hold_s" in args:
            point["hold_s"] = args["hold_s"]
        pts = _points(core, [point])
        core.fleet.set_route(v, pts, "goto", core._now)
        core._event(v.vid, "retask", f"goto {_where(core, pts[0].point)}")
        return f"{core.fleet.label(v.vid)}: goal {_where(core, pts[0].point)} (leg 1/1)"

    def route(args: Mapping[str, Any]) -> str:
        v = _vehicle(core, args)
        pts = _points(core, args.get("points"))
        core.fleet.set_route(v, pts, "route", core._now)
        core._event(v.vid, "retask", f"route of {len(pts)} points")
        return f"{core.fleet.label(v.vid)}: route of {len(pts)} points (leg 1/{len(pts)})"

    def hold(args: Mapping[str, Any]) -> str:
        v = _vehicle(core, args)
        f = core.fleet
        pc = core.cfg.planner
        here = f.stopping_point(v, pc.max_accel_mps2, pc.safety_lag_s)
        if here is None:
            raise Refused(f"{f.label(v.vid)} has no position yet")
        f.routes.pause(v.slot, here, core._now)
        core._event(v.vid, "retask", f"hold at {_xyz(here)}")
        return f"{f.label(v.vid)}: holding at {_xyz(here)} " \
            f"(resume continues leg {f.routes.leg_text(v.slot)})"

    def resume(args: Mapping[str, Any]) -> str:
        f = core.fleet
        vs = [_vehicle(core, args)] if "vehicle" in args else \
            [v for v in f.by_slot if f.routes.paused(v.slot)]
        if not vs:
            raise Refused("no vehicle is on hold")
        for v in vs:
            if not f.routes.paused(v.slot):
                raise Refused(f"{f.label(v.vid)} is not on hold")
        for v in vs:
            f.routes.resume(v.slot, core._now)
            core._event(v.vid, "retask", f"resume leg {f.routes.leg_text(v.slot)}")
        return "resumed " + ", ".join(f"{f.label(v.vid)} (leg {f.routes.leg_text(v.slot)})"
                                      for v in vs)

    return {"goto": goto, "route": route, "hold": hold, "resume": resume}
