"""Route following for the global guide: plans routes beside the tick, moves aim points on."""

from __future__ import annotations

import numpy as np

from companion.apf.arrays import EPS, BoolArray, FloatArray, IntArray, row_norm, take_rows, true_rows
from companion.apf.data import Memory
from companion.apf.field import ObstacleField
from companion.config import PlannerConfig
from companion.geometry.guide import Guide, GuideInputs, GuideJob, GuideResult

GUIDE_ROUTES_PER_UPDATE = 4  # routes planned per update_guide call (the rest wait a tick) ...
GUIDE_EDGES_PER_UPDATE = 100_000  # ... fewer on a large graph: about this many edges searched
GUIDE_PAIRS_PER_UPDATE = 2000  # candidate edges tested per call while the graph is built
GUIDE_CAPTURE_M = 10.0  # a route point this close is passed: aim at the next one


class RouteFollower:
    """The guide's routes per vehicle id and the aim points they set in the shared memory."""

    def __init__(self, mem: Memory, cfg: PlannerConfig, geo: ObstacleField) -> None:
        self._mem = mem  # the planner's per-vehicle memory (wp, has_wp, need_route, ...)
        self._t = 0.0
        self._last: tuple[IntArray, FloatArray, FloatArray, BoolArray] | None = None
        self._generation = -1  # counts geometries (reset); the first is 0
        self.reset(cfg, geo)

    def reset(self, cfg: PlannerConfig, geo: ObstacleField) -> None:
        """Start over on a new geometry (or config): every route is planned anew."""
        self.cfg = cfg
        self._field = geo
        self._guide: Guide | None = None  # built at the first route needed
        self._generation += 1  # a GuideJob's result for an older geometry is dropped
        self._routes: dict[int, tuple[FloatArray, FloatArray, int]] = {}
        self._mem.need_route[:] = True
        self._mem.has_wp[:] = False

    def track(self, t: float, ids: IntArray, p: FloatArray, g: FloatArray, active: BoolArray) -> None:
        """Record the last step's time and rows (ids, p, g, active): the guide works on them."""
        self._t = t
        self._last = (ids, p, g, active)

    def update_guide(self, max_routes: int = GUIDE_ROUTES_PER_UPDATE) -> list[tuple[int, FloatArray]]:
        """Plan the routes asked for since the last tick and move each route point on.

        Call it after ``step`` (the daemon and simulate do, once per tick); it plans at most
        ``max_routes`` routes per call so its cost per tick stays bounded. Returns the routes
        planned in this call as (vehicle id, points (K, 2) ending at the goal).
        """
        last = self._guide_last()
        if last is None:
            return []
        ids, p, g, active = last
        if self._guide is None:
            self._guide = Guide.from_inputs(self._guide_inputs(p, g))
        guide = self._guide
        planned: list[tuple[int, FloatArray]] = []
        if not guide.build(GUIDE_PAIRS_PER_UPDATE):
            return planned  # still preparing the graph: APF alone meanwhile
        due = self._take_due(guide, active, max_routes)
        if due.size:
            blocked = guide.blocked(take_rows(p, due), take_rows(g, due))
            for row, blk in zip(due.tolist(), blocked.tolist(), strict=True):
                route = guide.route(p[row], g[row]) if blk else None
                if self._install_route(row, int(ids[row]), route, p[row]):
                    assert route is not None
                    planned.append((int(ids[row]), route))
        self._advance_routes(ids, p, active)
        return planned

    def _guide_last(self) -> tuple[IntArray, FloatArray, FloatArray, BoolArray] | None:
        """The last step's rows (ids, p, g, active) if the guide has work to do, else None."""
        if not self.cfg.global_guide or self._last is None or self._field.empty:
            return None
        if self._mem.ids.shape != self._last[0].shape:
            return None
        return self._last

    def _guide_inputs(self, p: FloatArray, g: FloatArray) -> GuideInputs:
        """What this geometry's Guide is built from (the fleet's extent for an open field)."""
        return GuideInputs(self._field.obstacles.centers, self._field.obstacles.radii,
                           self._field.shapes,
                           self.cfg.guide_margin_m, np.concatenate([p, g]))

    def _take_due(self, guide: Guide, active: BoolArray, max_routes: int) -> IntArray:
        """Rows whose route is asked for, within the per-call budget; marked as taken."""
        budget = max(1, min(max_routes, GUIDE_EDGES_PER_UPDATE // max(1, guide.edges.shape[0])))
        due = true_rows(self._mem.need_route & active)[:budget]
        self._mem.need_route[due] = False
        return due

    def _install_route(self, row: int, vid: int, route: FloatArray | None, p: FloatArray) -> bool:
        """Follow ``route`` from position ``p`` (or none: APF alone); True if one is followed."""
        mem = self._mem
        if route is None or route.shape[0] < 2:
            self._routes.pop(vid, None)  # in sight of the goal, or no way round: APF alone
            mem.has_wp[row] = False
            return False
        seg = row_norm(np.diff(route, axis=0))
        rest = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
        self._routes[vid] = (route, rest, 0)
        mem.window_t0[row] = self._t  # a new route is not a stall
        mem.window_dist[row] = float(np.hypot(*(route[0] - p))) + rest[0]
        # A longer way round is not a setback: the overdue clock keeps running.
        mem.best_d[row] = max(float(mem.best_d[row]), float(mem.window_dist[row]))
        return True

    # The same work split for a daemon that runs the guide in a worker thread: ``guide_job``
    # and ``apply_guide`` on the loop (cheap), ``GuideJob.run`` in the worker, and
    # ``advance_routes`` on the loop every tick. ``update_guide`` is the inline form.

    def guide_job(self, max_routes: int = GUIDE_ROUTES_PER_UPDATE) -> GuideJob | None:
        """The guide work due after this tick's ``step``, or None; marks those routes taken."""
        last = self._guide_last()
        if last is None:
            return None
        ids, p, g, active = last
        if self._guide is None:
            none = np.zeros(0, dtype=np.int64)
            return GuideJob(self._generation, self._guide_inputs(p, g), None, none,
                            np.zeros((0, 2)), np.zeros((0, 2)))
        guide = self._guide
        due = self._take_due(guide, active, max_routes)
        if not due.size:
            return None
        return GuideJob(self._generation, None, guide, ids[due].copy(), take_rows(p, due), take_rows(g, due))

    def apply_guide(self, result: GuideResult) -> list[tuple[int, FloatArray]]:
        """Take a finished job's Guide and routes; returns the routes now followed."""
        if result.generation != self._generation:
            return []  # the geometry changed meanwhile: the next job plans on the new one
        if self._guide is None:
            self._guide = result.guide
        mem = self._mem
        planned: list[tuple[int, FloatArray]] = []
        if self._last is None or not result.vids.size:
            return planned
        p = self._last[1]
        rows = {int(v): r for r, v in enumerate(mem.ids.tolist())}
        for vid, goal, route in zip(result.vids.tolist(), result.goals, result.routes, strict=True):
            row = rows.get(int(vid))
            if row is None or row >= p.shape[0]:
                continue  # gone meanwhile
            if row_norm((mem.goal[row, :2] - goal)[None])[0] > EPS:
                mem.need_route[row] = True  # the goal moved meanwhile: plan again
                continue
            if self._install_route(row, int(vid), route, p[row]):
                assert route is not None
                planned.append((int(vid), route))
        return planned

    def advance_routes(self) -> None:
        """Move each followed route's aim point on (the loop's part of the guide, per tick)."""
        if self._guide is None or self._last is None:
            return
        ids, p, _, active = self._last
        if self._mem.ids.shape == ids.shape:
            self._advance_routes(ids, p, active)

    def _advance_routes(self, ids: IntArray, p: FloatArray, active: BoolArray) -> None:
        """Aim each routed vehicle at its route point in sight; drop routes whose goal is in sight."""
        mem = self._mem
        guide = self._guide
        assert guide is not None
        rows = [r for r, vid in enumerate(ids.tolist()) if vid in self._routes and active[r]]
        if not rows:
            return
        entries = [self._routes[int(ids[r])] for r in rows]
        cur = np.array([e[0][e[2]] for e in entries])
        nxt = np.array([e[0][min(e[2] + 1, e[0].shape[0] - 1)] for e in entries])
        pr = p[rows]
        close = np.hypot(*(cur - pr).T) < GUIDE_CAPTURE_M
        sight = guide.visible(pr, nxt)
        for j, r in enumerate(rows):
            route, rest, k = entries[j]
            if (close[j] or sight[j]) and k + 1 < route.shape[0]:
                k += 1
            vid = int(ids[r])
            if k >= route.shape[0] - 1:
                del self._routes[vid]  # the goal itself is next: plain attraction
                mem.has_wp[r] = False
                continue
            self._routes[vid] = (route, rest, k)
            mem.wp[r] = route[k]
            mem.wp_rest[r] = rest[k]
            mem.has_wp[r] = True

    @property
    def routes_held(self) -> int:
        """How many vehicles follow a guide route now."""
        return len(self._routes)

    def route_of(self, vid: int) -> FloatArray | None:
        """The route points still ahead of vehicle ``vid`` (K, 2), or None without a route."""
        e = self._routes.get(vid)
        if e is None:
            return None
        route, _, k = e
        out: FloatArray = route[k:]
        return out
