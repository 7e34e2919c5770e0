"""Sans-IO spatial sharding: square cells of the shared ENU frame and which of them to subscribe to.

A companion publishes each own vehicle's state on the topic of the cell it is in and
subscribes to every cell that meets the square of half-side ``view_m`` around each own
vehicle. A cell is dropped only once it is ``hysteresis_m`` further out, and only after the
cells that replace it are subscribed (the caller acknowledges with ``added`` before it sends
the unsubscribe), so the square is covered at every instant (docs/swarm.md, "Cells").
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from companion.config import PlannerConfig, SwarmConfig

Cell = tuple[int, int]  # (east index, north index): the cell [cx*L, (cx+1)*L) x [cy*L, (cy+1)*L)

CELL_HYSTERESIS_M = 25.0  # a cell is kept this far past the view before it is unsubscribed


def view_m(planner: PlannerConfig, swarm: SwarmConfig) -> float:
    """Half-side of the square a companion must hear: the brake's "near" distance.

    r_u + s + 2 v_max max(state_stale_s, brake_after_s): every neighbour the planner reacts to
    (r_u + s), with room for both aircraft to close while states go stale or the brake
    waits, so a neighbour is heard seconds before it matters (and a subscription round trip
    is far shorter than that).
    """
    return (planner.danger_radius_m + planner.warning_band_m
            + 2.0 * planner.max_speed_mps * max(swarm.state_stale_s, swarm.brake_after_s))


@dataclass(frozen=True)
class CellGrid:
    """Square cells of side ``size_m`` with a corner at the shared ENU origin."""

    size_m: float

    def cell(self, east_m: float, north_m: float) -> Cell:
        """The cell holding a point (a point on an edge belongs to the cell east/north of it)."""
        return math.floor(east_m / self.size_m), math.floor(north_m / self.size_m)

    def cells_in_square(self, east_m: float, north_m: float, half_m: float) -> set[Cell]:
        """Every cell that meets the closed square of half-side ``half_m`` around a point."""
        x0, y0 = self.cell(east_m - half_m, north_m - half_m)
        x1, y1 = self.cell(east_m + half_m, north_m + half_m)
        return {(x, y) for x in range(x0, x1 + 1) for y in range(y0, y1 + 1)}

    def distance_m(self, east_m: float, north_m: float, c: Cell) -> float:
        """Horizontal distance from a point to a cell (0 inside it)."""
        x0, y0 = c[0] * self.size_m, c[1] * self.size_m
        dx = max(x0 - east_m, 0.0, east_m - (x0 + self.size_m))
        dy = max(y0 - north_m, 0.0, north_m - (y0 + self.size_m))
        return math.hypot(dx, dy)


@dataclass(frozen=True)
class CellChange:
    """Subscribe ``add`` first; once the broker has acknowledged it, unsubscribe ``remove``."""

    add: frozenset[Cell]
    remove: frozenset[Cell]

    def __bool__(self) -> bool:
        return bool(self.add or self.remove)


class CellView:
    """The cells one companion is subscribed to, and what to change as its vehicles move."""

    def __init__(self, grid: CellGrid, view_m: float, hysteresis_m: float = CELL_HYSTERESIS_M) -> None:
        if view_m <= 0.0 or hysteresis_m < 0.0:
            raise ValueError(f"view {view_m} m and hysteresis {hysteresis_m} m must be positive")
        self.grid = grid
        self.view_m = view_m
        self.hysteresis_m = hysteresis_m
        self.active: set[Cell] = set()  # subscribed and acknowledged
        self.changes = 0  # subscription changes carried out (add or remove), for the status line

    def needed(self, own_en: Iterable[tuple[float, float]]) -> set[Cell]:
        """The cells that must be subscribed for these own positions (east, north)."""
        out: set[Cell] = set()
        for e, n in own_en:
            out |= self.grid.cells_in_square(e, n, self.view_m)
        return out

    def plan(self, own_en: Iterable[tuple[float, float]]) -> CellChange:
        """What to subscribe and, after that, unsubscribe to follow these own positions."""
        pts = list(own_en)
        need = self.needed(pts)
        keep: set[Cell] = set()
        for e, n in pts:
            keep |= self.grid.cells_in_square(e, n, self.view_m + self.hysteresis_m)
        # With no position yet (pts empty) keep what we have: nothing to follow.
        remove = self.active - keep if pts else set()
        return CellChange(frozenset(need - self.active), frozenset(remove))

    def added(self, cells: Iterable[Cell]) -> None:
        """The broker acknowledged these subscriptions."""
        before = len(self.active)
        self.active |= set(cells)
        self.changes += len(self.active) - before

    def removed(self, cells: Iterable[Cell]) -> None:
        """These subscriptions are gone (unsubscribed)."""
        before = len(self.active)
        self.active -= set(cells)
        self.changes += before - len(self.active)

    def reset(self) -> None:
        """The connection was lost: a new session starts with no subscription."""
        self.active.clear()

    def covers(self, east_m: float, north_m: float, margin_m: float = 0.0) -> bool:
        """True if every cell within ``margin_m`` of the point is subscribed."""
        c = self.grid.cell(east_m, north_m)
        if c not in self.active:
            return False
        if margin_m <= 0.0:
            return True
        reach = max(1, math.ceil(margin_m / self.grid.size_m))
        for dx in range(-reach, reach + 1):
            for dy in range(-reach, reach + 1):
                d = (c[0] + dx, c[1] + dy)
                if d not in self.active and self.grid.distance_m(east_m, north_m, d) <= margin_m:
                    return False
        return True
