"""Route progress per vehicle, sans-IO: positions and time in, each vehicle's goal row out.

``RouteTable`` keeps, per fleet slot, the route being flown (ENU), its leg, and an explicit
``LegState``; ``step`` advances the vehicles that reached their point (acceptance radius,
then the hold) and writes the next point into the goal row the planner reads. The planner's
own maths is untouched: a leg's point enters it as the goal, so avoidance never stops,
holds included. A one-point route without a hold costs nothing per tick (not watched).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import RoutePoint
from companion.geodesy import EnuFrame
from companion.scenario import resolve_point

FloatArray = NDArray[np.float64]


class LegState(enum.Enum):
    """Where a vehicle is on its route."""

    FLYING = "flying"  # towards the leg's point
    HOLDING = "holding"  # at the leg's point until its hold time is over
    DONE = "done"  # the last point reached and held: arrival (on_arrival, or its action)
    PAUSED = "paused"  # `companion hold`: the goal is where it was; resume picks the leg up


_LEG_STATES = list(LegState)
_FLYING, _HOLDING, _DONE, _PAUSED = (_LEG_STATES.index(s) for s in LegState)


@dataclass(frozen=True)
class ResolvedRoute:
    """A route in the fleet's ENU frame: (K, 3) points and per-point hold, speed, acceptance."""

    points: FloatArray
    hold_s: FloatArray
    speed_mps: FloatArray  # NaN: the planner's own speeds
    accept_m: FloatArray
    actions: tuple[str, ...]
    seqs: tuple[int, ...]
    source: str

    @property
    def legs(self) -> int:
        """How many points."""
        return int(self.points.shape[0])


def resolve_route(points: tuple[RoutePoint, ...], frame: EnuFrame, default_accept_m: float,
                  source: str) -> ResolvedRoute:
    """RoutePoints (ENU or geodetic) in ``frame``; NaN acceptance becomes the default."""
    enu = np.array([resolve_point(p.point, frame) for p in points], dtype=np.float64).reshape(-1, 3)
    accept = np.array([p.acceptance_m for p in points], dtype=np.float64)
    return ResolvedRoute(
        enu, np.array([p.hold_s for p in points], dtype=np.float64),
        np.array([p.speed_mps for p in points], dtype=np.float64),
        np.where(np.isnan(accept), default_accept_m, accept),
        tuple(p.action for p in points), tuple(p.seq for p in points), source)


@dataclass(frozen=True)
class RouteNote:
    """A route event for the log and the flight log (slot: the fleet slot)."""

    slot: int
    event: str
    detail: str


class RouteTable:
    """Every vehicle's route progress; ``goals`` is the fleet's goal array (written in place)."""

    def __init__(self, goals: FloatArray) -> None:
        n = goals.shape[0]
        self.goals = goals
        self.routes: list[ResolvedRoute | None] = [None] * n
        self.leg = np.zeros(n, dtype=np.int64)
        self.state = np.full(n, _FLYING, dtype=np.int8)
        self.hold_until = np.full(n, math.inf)
        self.watch = np.zeros(n, dtype=bool)  # checked every tick: more legs, or a hold
        self.speed_mps = np.full(n, np.nan)  # the current leg's speed cap
        self.accept_m = np.zeros(n)
        self.notes: list[RouteNote] = []
        self.assigned: list[int] = []  # slots given a route since the last take (flight log)

    # The one place a slot's state changes.

    def _to(self, s: int, state: LegState, now: float) -> None:
        code = _LEG_STATES.index(state)
        self.state[s] = code
        r = self.routes[s]
        if r is None:
            return
        k = int(self.leg[s])
        if state is LegState.FLYING:
            self.goals[s] = r.points[k]
            self.speed_mps[s] = r.speed_mps[k]
            self.accept_m[s] = r.accept_m[k]
            self.hold_until[s] = math.inf
            last = k == r.legs - 1
            self.watch[s] = not last or r.hold_s[k] > 0.0 or r.actions[k] != "waypoint"
        elif state is LegState.HOLDING:
            self.hold_until[s] = now + float(r.hold_s[k])
            self.notes.append(RouteNote(s, "hold", f"{r.hold_s[k]:g} s at leg {k + 1} of {r.legs}"))
        elif state is LegState.DONE:
            self.watch[s] = False
            self.notes.append(RouteNote(s, "route_done", f"{r.legs} legs ({r.source})"))
        elif state is LegState.PAUSED:
            self.watch[s] = False

    def assign(self, s: int, route: ResolvedRoute, now: float) -> None:
        """Fly ``route`` from its first point (replacing whatever slot ``s`` flew)."""
        self.routes[s] = route
        self.assigned.append(s)
        self.leg[s] = 0
        self._to(s, LegState.FLYING, now)
        self.notes.append(RouteNote(s, "leg", self.leg_text(s)))

    def pause(self, s: int, pos: FloatArray, now: float) -> None:
        """Hold where it is (the planner keeps it there, avoiding as ever)."""
        self.goals[s] = pos
        self.speed_mps[s] = np.nan
        self._to(s, LegState.PAUSED, now)

    def resume(self, s: int, now: float) -> bool:
        """Continue the leg a pause interrupted (False: not paused)."""
        if self.state[s] != _PAUSED or self.routes[s] is None:
            return False
        self._to(s, LegState.FLYING, now)
        return True

    # Queries

    def paused(self, s: int) -> bool:
        """True while ``companion hold`` holds slot ``s``."""
        return bool(self.state[s] == _PAUSED)

    def done(self, slots: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Rows whose route is over (arrival counts), or flying the last point unwatched."""
        st = self.state[slots]
        out: NDArray[np.bool_] = (st == _DONE) | ((st == _FLYING) & ~self.watch[slots])
        return out

    def leg_text(self, s: int) -> str:
        """``k/n`` of slot ``s`` (``1/1`` with no route yet)."""
        r = self.routes[s]
        if r is None:
            return "1/1"
        k = min(int(self.leg[s]) + 1, r.legs)
        return f"{k}/{r.legs}"

    def action(self, s: int) -> str:
        """The last reached point's action ("waypoint", "land", "rtl")."""
        r = self.routes[s]
        return r.actions[int(self.leg[s])] if r is not None else "waypoint"

    # The tick

    def step(self, slots: NDArray[np.int64], pos: FloatArray, now: float) -> None:
        """Advance the watched rows: reached (horizontal distance <= acceptance), held, next."""
        w = self.watch[slots]
        if not w.any():
            return
        rows = np.flatnonzero(w)
        s_w = slots[rows]
        p = pos[rows]
        d = np.hypot(p[:, 0] - self.goals[s_w, 0], p[:, 1] - self.goals[s_w, 1])
        st = self.state[s_w]
        reached = (st == _FLYING) & (d <= self.accept_m[s_w])
        held = (st == _HOLDING) & (now >= self.hold_until[s_w])
        for s in s_w[reached | held].tolist():
            self._advance(s, now)

    def _advance(self, s: int, now: float) -> None:
        r = self.routes[s]
        assert r is not None
        k = int(self.leg[s])
        if self.state[s] == _FLYING and r.hold_s[k] > 0.0:
            self._to(s, LegState.HOLDING, now)
            return
        if k == r.legs - 1 or r.actions[k] != "waypoint":
            self._to(s, LegState.DONE, now)
            return
        self.leg[s] = k + 1
        self._to(s, LegState.FLYING, now)
        self.notes.append(RouteNote(s, "leg", self.leg_text(s)))
