"""The APF planner of docs/apf-spec.md: pure numpy, vectorised over vehicles, SI units, ENU.

Horizontal guidance is the paper's planar APF; altitude is held towards the goal's altitude
by a separate bounded proportional law (the paper is two-dimensional), within the altitude
limits. UAV pairs further apart in height than the vertical bands do not repel. Manned
traffic (companion.traffic) is a moving obstacle: the clearance to its predicted protection
volume drives the clearance form of [7]-[8] and the safety filter, as an obstacle's does.

The parts live in companion.apf (potentials, neighbours, pairs, obstacles, escape, safety,
routes); this module holds the tick that ties them together and re-exports the public API.
"""

from __future__ import annotations

import math

import numpy as np

from companion.apf.arrays import (
    EPS,
    NO_TARGET,
    BoolArray,
    FloatArray,
    IntArray,
    any_true,
    row_dot,
    row_norm,
    stack_xy,
    take_rows,
    true_rows,
    where_rows,
)
from companion.apf.data import FleetInput, Memory, Obstacles, PlanOutput
from companion.apf.escape import SIDE_LEFT, SIDE_RIGHT, UAV_ESCAPE_RADIUS_FACTOR, escape
from companion.apf.field import ObstacleField
from companion.apf.neighbours import NEIGHBOUR_SKIN_M, Candidates, candidates
from companion.apf.obstacles import (
    TRAFFIC_VERTICAL_MARGIN_M,
    LevelPairs,
    level_pairs,
    obstacle_forces,
    push_off_obstacles,
    traffic_forces,
)
from companion.apf.pairs import (
    OVERDUE_GOAL_RADII,
    OVERDUE_PROGRESS_M,
    OVERDUE_TIE_S,
    PREDICT_HORIZON_S,
    GiveWay,
    overdue_times,
    uav_forces,
)
from companion.apf.potentials import (
    attraction,
    attraction_toward,
    clearance_repulsion_magnitude,
    obstacle_potential,
    obstacle_repulsion_magnitude,
    uav_potential,
    uav_repulsion_magnitude,
)
from companion.apf.push import PREDICT_MIN_REL_SPEED_MPS
from companion.apf.routes import (
    GUIDE_CAPTURE_M,
    GUIDE_EDGES_PER_UPDATE,
    GUIDE_PAIRS_PER_UPDATE,
    GUIDE_ROUTES_PER_UPDATE,
    RouteFollower,
)
from companion.apf.safety import brake, shape_velocity, slide, speed_limits
from companion.apf.traffic_exits import (
    Conflicts,
    Course,
    conflicts,
    drop_rows,
    timed_clear,
    traffic_exits,
    traffic_waits,
)
from companion.config import PlannerConfig, TrafficConfig
from companion.geometry.guide import GuideJob, GuideResult
from companion.geometry.shapes import Shapes
from companion.traffic import TrafficTracks

# The public API, imported from here. The constants are the parts' own (read there: a test
# or sweep that patches one, e.g. OVERDUE_GOAL_RADII, patches companion.apf.pairs).
__all__ = [
    "ARRIVAL_HYSTERESIS",
    "GUIDE_CAPTURE_M",
    "GUIDE_EDGES_PER_UPDATE",
    "GUIDE_PAIRS_PER_UPDATE",
    "GUIDE_ROUTES_PER_UPDATE",
    "NEIGHBOUR_SKIN_M",
    "NO_TARGET",
    "OVERDUE_GOAL_RADII",
    "OVERDUE_PROGRESS_M",
    "OVERDUE_TIE_S",
    "PREDICT_HORIZON_S",
    "PREDICT_MIN_REL_SPEED_MPS",
    "SIDE_LEFT",
    "SIDE_RIGHT",
    "TRAFFIC_DESCEND_FLOOR_M",
    "TRAFFIC_VERTICAL_MARGIN_M",
    "UAV_ESCAPE_RADIUS_FACTOR",
    "BoolArray",
    "FleetInput",
    "FloatArray",
    "IntArray",
    "Obstacles",
    "PlanOutput",
    "Planner",
    "attraction",
    "clearance_repulsion_magnitude",
    "obstacle_potential",
    "obstacle_repulsion_magnitude",
    "uav_potential",
    "uav_repulsion_magnitude",
]

ARRIVAL_HYSTERESIS = 2.0  # an arrived vehicle stays arrived within this many tolerances
TRAFFIC_DESCEND_FLOOR_M = 5.0  # "descend" never aims lower than this above the origin
# An obstacle's or aircraft's push weaker than this (m/s) does not veto a give-way turned
# against it: at the edge of an obstacle's band (0.1-0.3 m/s) the veto put the yielder on
# the classic push, capped at 100 m/s below about 50 m, and a crossing yielder backed off
# 25 m. 1 m/s is the push about 22 m outside an obstacle at the default gains.
GIVE_WAY_VETO_PUSH_MPS = 1.0


def _rows(f: FleetInput, keep: BoolArray) -> FleetInput:
    """The sub-fleet of rows where ``keep`` is true."""
    return FleetInput(
        ids=np.asarray(f.ids)[keep],
        pos=np.asarray(f.pos).reshape(-1, 3)[keep],
        vel=np.asarray(f.vel).reshape(-1, 3)[keep],
        goals=np.asarray(f.goals).reshape(-1, 3)[keep],
        travelled_m=np.asarray(f.travelled_m)[keep],
        controllable=None if f.controllable is None else np.asarray(f.controllable)[keep],
        extra_radius_m=None if f.extra_radius_m is None else np.asarray(f.extra_radius_m)[keep],
        hold_s=None if f.hold_s is None else np.asarray(f.hold_s)[keep],
    )


def _with_zero_up(v: FloatArray) -> FloatArray:
    """(N, 2) ENU rows as (N, 3) with a zero up component."""
    out: FloatArray = np.zeros((v.shape[0], 3))
    out[:, 0] = v[:, 0]
    out[:, 1] = v[:, 1]
    return out


class Planner:
    """Computes velocity setpoints for a fleet each tick; deterministic, no I/O, no clock."""

    def __init__(
        self, cfg: PlannerConfig, obstacles: Obstacles | None = None, shapes: Shapes | None = None,
        traffic_cfg: TrafficConfig | None = None,
    ) -> None:
        self.cfg = cfg
        self.traffic_cfg = traffic_cfg or TrafficConfig()
        self._traffic: TrafficTracks | None = None  # this tick's aircraft (step's argument)
        self._mem = Memory()
        self._t = 0.0
        self._set_geometry(obstacles or Obstacles.none(), shapes or Shapes())
        self._follow = RouteFollower(self._mem, cfg, self._field)  # the global guide's routes

    def _set_geometry(self, obstacles: Obstacles, shapes: Shapes) -> None:
        self.obstacles = obstacles
        self.shapes = shapes
        self._field = ObstacleField(self.cfg, obstacles, shapes)
        self._cand: Candidates | None = None

    def reconfigure(self, cfg: PlannerConfig, obstacles: Obstacles, shapes: Shapes | None = None,
                    traffic_cfg: TrafficConfig | None = None) -> None:
        """Swap gains and obstacles (SIGHUP) keeping per-vehicle memory; routes are planned anew."""
        self.cfg = cfg
        if traffic_cfg is not None:
            self.traffic_cfg = traffic_cfg
        self._set_geometry(obstacles, shapes or Shapes())
        self._follow.reset(cfg, self._field)
        self._mem.target[self._mem.target >= 0] = NO_TARGET

    # -- the global guide (called beside the tick, never inside it; companion.apf.routes) -----

    def update_guide(self, max_routes: int = GUIDE_ROUTES_PER_UPDATE) -> list[tuple[int, FloatArray]]:
        """Plan the routes asked for since the last tick and move each route point on (inline)."""
        return self._follow.update_guide(max_routes)

    def guide_job(self, max_routes: int = GUIDE_ROUTES_PER_UPDATE) -> GuideJob | None:
        """The guide work due after this tick's ``step``, or None; marks those routes taken."""
        return self._follow.guide_job(max_routes)

    def apply_guide(self, result: GuideResult) -> list[tuple[int, FloatArray]]:
        """Take a finished job's Guide and routes; returns the routes now followed."""
        return self._follow.apply_guide(result)

    def advance_routes(self) -> None:
        """Move each followed route's aim point on (the loop's part of the guide, per tick)."""
        self._follow.advance_routes()

    @property
    def routes_held(self) -> int:
        """How many vehicles follow a guide route now."""
        return self._follow.routes_held

    def route_of(self, vid: int) -> FloatArray | None:
        """The route points still ahead of vehicle ``vid`` (K, 2), or None without a route."""
        return self._follow.route_of(vid)

    # -- the tick ---------------------------------------------------------------------------

    def step(self, fleet: FleetInput, dt_s: float,
             traffic: TrafficTracks | None = None) -> PlanOutput:
        """Return the setpoints for this tick (dt_s is the tick period) and update memory.

        ``traffic``: the manned aircraft to keep clear of this tick (None: none). Rows with a
        non-finite position, velocity, goal or travelled distance get a zero command and take
        no part in the tick (they are the caller's bug or a hostile input, and must not poison
        the neighbours' forces).
        """
        self._traffic = traffic if traffic is not None and traffic.k else None
        n = fleet.n
        total = float(np.sum(fleet.pos) + np.sum(fleet.vel) + np.sum(fleet.goals)
                      + np.sum(fleet.travelled_m))
        if fleet.extra_radius_m is not None:
            total += float(np.sum(fleet.extra_radius_m))
        if math.isfinite(total):  # every value finite (an overflow only takes the slow path)
            return self._step(fleet, dt_s)
        valid = (
            np.isfinite(np.asarray(fleet.pos, dtype=np.float64).reshape(n, 3)).all(axis=1)
            & np.isfinite(np.asarray(fleet.vel, dtype=np.float64).reshape(n, 3)).all(axis=1)
            & np.isfinite(np.asarray(fleet.goals, dtype=np.float64).reshape(n, 3)).all(axis=1)
            & np.isfinite(np.asarray(fleet.travelled_m, dtype=np.float64).reshape(n))
        )
        if fleet.extra_radius_m is not None:
            valid &= np.isfinite(np.asarray(fleet.extra_radius_m, dtype=np.float64))
        if valid.all():
            return self._step(fleet, dt_s)
        sub = self._step(_rows(fleet, valid), dt_s)
        z3 = np.zeros((n, 3))
        out = PlanOutput(
            v_cmd=z3.copy(),
            arrived=np.zeros(n, dtype=bool),
            yielding=np.zeros(n, dtype=bool),
            escaping=np.zeros(n, dtype=bool),
            f_attract=z3.copy(),
            f_uav=z3.copy(),
            f_obstacle=z3.copy(),
            escape_target=np.full(n, NO_TARGET, dtype=np.int64),
        )
        for name in ("v_cmd", "arrived", "yielding", "escaping", "f_attract", "f_uav", "f_obstacle",
                     "escape_target"):
            getattr(out, name)[valid] = getattr(sub, name)
        return out

    @staticmethod
    def _give_way(f_u: FloatArray, give: GiveWay, f_push: FloatArray) -> FloatArray:
        """The UAV push with each give-way taken, unless it turns against an obstacle's push.

        A yield is a change of velocity towards the side that clears the other UAV; where
        that side is into an obstacle's or an aircraft's push (``f_push``, m/s) of at least
        GIVE_WAY_VETO_PUSH_MPS, the classic repulsion of the same pairs is flown instead,
        which the obstacle's push and the safety filter balance (a yield once steered a UAV
        into a protection volume).
        """
        against = give.giving & (row_dot(give.change, f_push) < 0.0)
        if any_true(against):
            against &= row_dot(f_push, f_push) >= GIVE_WAY_VETO_PUSH_MPS ** 2
        if not any_true(against):
            out: FloatArray = f_u + give.change
            return out
        return f_u + where_rows(against, give.push(against), give.change)

    def _wait_for_traffic(
        self, f: FloatArray, f_u: FloatArray, f_o: FloatArray, f_t: FloatArray, p: FloatArray,
        to_t: FloatArray, z: FloatArray, active: BoolArray, course: Course | None,
        got: Conflicts,
    ) -> tuple[FloatArray, BoolArray | None]:
        """The resultant with the attraction left out where a UAV waits for an aircraft to pass.

        A waiting UAV keeps every push (UAVs, obstacles) but the aircraft's only while it is
        inside half of the traffic band, so it hovers at the edge of the band rather than
        being pushed out to its far side (companion.apf.traffic_exits.traffic_waits).
        """
        assert self._traffic is not None
        waits, clear = traffic_waits(self.cfg, self.traffic_cfg, self._traffic, p, to_t, z,
                                    course, got)
        waits &= active
        if not any_true(waits):
            return f, None
        near = (clear < 0.5 * self.traffic_cfg.warning_band_m)[:, None]
        held = f_o - np.where(near, 0.0, f_t) + f_u
        out: FloatArray = np.where(waits[:, None], held, f)
        return out, waits

    def _exit_traffic(
        self, p: FloatArray, course: Course, z: FloatArray, vel_h: FloatArray, ctrl: BoolArray,
        in_traffic: BoolArray | None, got: Conflicts,
    ) -> tuple[BoolArray, FloatArray, FloatArray] | None:
        """Rows that fly to a corridor's edge, the leg there (N, 2; m) and its length (N,; m).

        A user who asked to ``hold`` inside a predicted volume gets that: such rows have none.
        """
        assert self._traffic is not None
        has, e = traffic_exits(self.cfg, self.traffic_cfg, self._traffic, p, course[0], z, course,
                               vel_h, self._mem.exiting, got)
        has &= ctrl
        if self.traffic_cfg.action == "hold" and in_traffic is not None:
            has &= ~in_traffic
        if not any_true(has):
            return None
        to_e = e - p
        return has, to_e, row_norm(to_e)

    def _step(self, fleet: FleetInput, dt_s: float) -> PlanOutput:
        """One tick over finite rows: the parts in order, force to velocity, memory updated."""
        cfg = self.cfg
        n = fleet.n
        self._t += dt_s
        ids = np.asarray(fleet.ids, dtype=np.int64)
        pos = np.asarray(fleet.pos, dtype=np.float64).reshape(n, 3)
        vel = np.asarray(fleet.vel, dtype=np.float64).reshape(n, 3)
        goals = np.asarray(fleet.goals, dtype=np.float64).reshape(n, 3)
        travelled = np.asarray(fleet.travelled_m, dtype=np.float64).reshape(n)
        ctrl = (
            np.ones(n, dtype=bool)
            if fleet.controllable is None
            else np.asarray(fleet.controllable, dtype=bool)
        )
        extra = (
            np.zeros(n) if fleet.extra_radius_m is None else np.asarray(fleet.extra_radius_m)
        )
        hold = None if fleet.hold_s is None else np.asarray(fleet.hold_s, dtype=np.float64)
        # Contiguous copies: numpy on strided (N, 2) views of (N, 3) rows is several times slower
        # (and a copy column by column is several times faster than np.ascontiguousarray).
        p, g = stack_xy(pos[:, 0], pos[:, 1]), stack_xy(goals[:, 0], goals[:, 1])
        to_g = g - p
        d_goal = row_norm(to_g)
        mem = self._mem
        mem.align(ids, self._t, goals, d_goal)
        moved_goal = np.zeros(n, dtype=bool)
        if not np.array_equal(mem.goal, goals):
            moved_goal = row_norm(mem.goal - goals) > EPS
        if any_true(moved_goal):
            mem.arrived[moved_goal] = False
            mem.side[moved_goal] = 0
            mem.need_route[moved_goal] = True
            mem.settled[moved_goal] = False
            mem.has_wp[moved_goal] = False
            mem.window_t0[moved_goal] = self._t
            mem.window_dist[moved_goal] = d_goal[moved_goal]
            mem.best_d[moved_goal] = d_goal[moved_goal]
            mem.best_t[moved_goal] = self._t
            mem.overdue[moved_goal] = False
            mem.goal = goals.copy()

        tol = cfg.arrival_tolerance_m
        vel_h = stack_xy(vel[:, 0], vel[:, 1])
        # Arrival also needs the point where the vehicle would come to rest within the
        # tolerance: braking at the acceleration limit, as an arrived one does, after the
        # velocity loop's lag (safety_lag_s). One that reaches its goal at speed (the daemon
        # restarted mid-cruise) would otherwise stop beyond it, inside the hysteresis ring,
        # and hold there; not arrived, the attraction brings it back.
        at_goal = d_goal <= tol
        speed_h = row_norm(vel_h)
        if any_true(at_goal):
            ahead_s = cfg.safety_lag_s + speed_h / (2.0 * cfg.max_accel_mps2)
            rest = to_g - vel_h * ahead_s[:, None]
            at_goal &= row_dot(rest, rest) <= tol * tol
        arrived = ctrl & (at_goal | (mem.arrived & (d_goal <= ARRIVAL_HYSTERESIS * tol)))
        active = ctrl & ~arrived

        f_a = attraction_toward(cfg, to_g, d_goal)
        # Global guide: aim at the route point in sight; [4] with the remaining route length
        # as d_g, so intermediate points are passed at cruise speed.
        to_t, d_route = to_g, d_goal
        routed = true_rows(mem.has_wp & active) if any_true(mem.has_wp) else None
        if routed is not None and routed.size:
            to_t, d_route = to_g.copy(), d_goal.copy()
            to_t[routed] = take_rows(mem.wp, routed) - take_rows(p, routed)
            d_wp = row_norm(take_rows(to_t, routed))
            d_route[routed] = d_wp + mem.wp_rest[routed]
            scale = np.minimum(d_route[routed], cfg.goal_radius_m) / np.maximum(d_wp, EPS)
            f_a[routed] = cfg.attraction_gain_per_s * take_rows(to_t, routed) * scale[:, None]
        overdue = overdue_times(cfg, mem, self._t, d_route, active)
        cand = self._cand = candidates(self._cand, cfg, self._field, ids, p, extra)
        f_u, yielding, uav_best, pairs, give = uav_forces(
            cfg, cand, p, ids, travelled, active, extra, vel_h, d_goal, arrived, mem.settled & ctrl,
            pos[:, 2], overdue, f_a,
        )
        f_o, obs_best, obs_best_mag, obs_best_unit, obs_pairs = obstacle_forces(
            cfg, self._field, cand, p)
        traffic_pairs = None
        in_traffic = None
        f_t: FloatArray | None = None
        z_below = np.full(n, np.inf)
        course = (to_t, speed_h, cfg.max_speed_mps) if cfg.traffic_timed else None
        lp: LevelPairs | None = None
        if self._traffic is not None:
            # The (UAV, aircraft) pairs at one level in the band: one set for every traffic rule.
            lp = level_pairs(self.traffic_cfg, self._traffic, p, pos[:, 2])
            f_t, in_traffic, z_below, traffic_pairs = traffic_forces(
                cfg, self.traffic_cfg, self._traffic, p, pos[:, 2], lp)
        if give is not None:
            f_u = self._give_way(f_u, give, f_o if f_t is None else f_o + f_t)
        if cfg.obstacle_priority and (self.obstacles.m or self._field.index is not None):
            push_off_obstacles(self._field, p, ids, f_u, obs_best, obs_best_unit)
        f = f_a + f_u + f_o
        waiting: BoolArray | None = None
        exiting = np.zeros(n, dtype=bool)
        if f_t is not None:
            assert self._traffic is not None
            if course is not None:
                # A leg that, timed, keeps clear of every aircraft near needs no push.
                free = timed_clear(cfg, self.traffic_cfg, self._traffic, p, pos[:, 2], to_t, vel_h,
                                   lp)
                free &= (f_t[:, 0] != 0.0) | (f_t[:, 1] != 0.0)
                if any_true(free):
                    f_t = np.where(free[:, None], 0.0, f_t)
                    traffic_pairs = drop_rows(traffic_pairs, free)
            f_o = f_o + f_t  # reported with the obstacles' push: traffic is a moving obstacle
            f = f + f_t
            # The timed conflicts (both rules below ask for the same ones; neither, none).
            got = (conflicts(self.traffic_cfg, self._traffic, p, pos[:, 2], course, lp)
                   if cfg.traffic_wait or course is not None else None)
            if cfg.traffic_wait:
                assert got is not None
                f, waiting = self._wait_for_traffic(f, f_u, f_o, f_t, p, to_t, pos[:, 2], active,
                                                    course, got)
            exits = None
            if course is not None:
                assert got is not None
                exits = self._exit_traffic(p, course, pos[:, 2], vel_h, ctrl, in_traffic, got)
            if exits is not None:
                exiting, to_e, d_e = exits
                # To the corridor's edge and hold there: attraction to it, the other pushes
                # kept, the aircraft's left out, and the filter's hard form of it too (an exit
                # may cross the track's line ahead of the aircraft: it is timed, every tick).
                f_e = attraction_toward(cfg, to_e, d_e) + f_u + f_o - f_t
                f = np.where(exiting[:, None], f_e, f)
                d_route = np.where(exiting, d_e, d_route)
                waiting = exiting if waiting is None else waiting | exiting
                traffic_pairs = drop_rows(traffic_pairs, exiting)

        escaping = np.zeros(n, dtype=bool)
        target = np.full(n, NO_TARGET, dtype=np.int64)
        if cfg.escape_enabled and n:
            # A UAV waiting for an aircraft to pass is not stuck in a local minimum.
            stuck = active if waiting is None else active & ~waiting
            f, escaping, target = escape(
                cfg, mem, self._t, self._field, p, to_t, ids, f_a, f_u, f_o, f, stuck, uav_best,
                obs_best, obs_best_mag, extra, d_route,
            )

        repelled = (f_u[:, 0] != 0.0) | (f_u[:, 1] != 0.0) | (f_o[:, 0] != 0.0) | (f_o[:, 1] != 0.0)
        if waiting is not None:
            repelled |= waiting  # no speed floor: it slows to a hover
        # A holding UAV that steps aside for a settling one flies (filtered) instead of braking;
        # so does one an aircraft's predicted volume comes at (traffic never yields).
        pushed = yielding & arrived
        if f_t is not None:
            pushed |= arrived & ctrl & ((f_t[:, 0] != 0.0) | (f_t[:, 1] != 0.0))
        if waiting is not None:
            pushed |= arrived & waiting  # a UAV holding at its goal flies to a corridor's edge
        moving = active | pushed
        limit = (speed_limits(cfg, vel_h, moving, obs_pairs, traffic_pairs, pairs, hold)
                 if cfg.safety_filter else None)
        if limit is not None and cfg.safety_slide:
            f = slide(f, limit, cfg.max_speed_mps if cfg.safety_slide_scaled else None)
        prev_h = stack_xy(mem.prev_cmd[:, 0], mem.prev_cmd[:, 1])
        v_h = shape_velocity(cfg, f, d_route, prev_h, vel_h, mem.had_cmd, dt_s, repelled, limit)
        braking = arrived & ~pushed
        if any_true(braking):
            v_h = where_rows(braking, brake(cfg, prev_h, dt_s), v_h)
        # The altitude hold aims at the goal's height within the altitude limits.
        z_goal = np.minimum(np.maximum(goals[:, 2], cfg.min_altitude_m), cfg.max_altitude_m)
        if in_traffic is not None and any_true(in_traffic):
            # Inside an aircraft's predicted protection volume: the configured way out.
            if self.traffic_cfg.action == "hold":
                v_h = np.where(in_traffic[:, None], brake(cfg, prev_h, dt_s), v_h)
            else:
                # Below the volume, but never below the floor (nor the altitude limit).
                floor = max(cfg.min_altitude_m, TRAFFIC_DESCEND_FLOOR_M)
                z_goal = np.where(in_traffic, np.maximum(np.minimum(z_goal, z_below), floor),
                                  z_goal)
        # np.minimum/np.maximum rather than np.clip: the same values at a fraction of the cost.
        vz = np.minimum(np.maximum(cfg.vertical_gain_per_s * (z_goal - pos[:, 2]),
                                   -cfg.max_climb_mps), cfg.max_climb_mps)
        prev_z = np.where(mem.had_cmd, mem.prev_cmd[:, 2], vel[:, 2])
        dz = cfg.max_accel_mps2 * dt_s
        vz = np.minimum(np.maximum(vz, prev_z - dz), prev_z + dz)
        # Column by column: concatenating and broadcasting (N, 1) masks is several times slower.
        v_cmd = np.empty((n, 3))
        v_cmd[:, 0] = np.where(ctrl, v_h[:, 0], 0.0)
        v_cmd[:, 1] = np.where(ctrl, v_h[:, 1], 0.0)
        v_cmd[:, 2] = np.where(ctrl, vz, 0.0)

        # Stall window for Algorithm 2's third trigger.
        due = self._t - mem.window_t0 >= cfg.stall_window_s
        if any_true(due):
            mem.window_t0[due] = self._t
            mem.window_dist[due] = d_route[due]

        mem.prev_cmd = v_cmd.copy()
        mem.had_cmd = ctrl.copy()
        mem.arrived = arrived
        mem.settled |= arrived
        mem.exiting = exiting
        self._follow.track(self._t, ids, p, g, active)
        zero = ~active
        yielding &= active
        escaping &= active
        f_a = where_rows(zero, 0.0, f_a)
        return PlanOutput(
            v_cmd=v_cmd,
            arrived=arrived,
            yielding=yielding,
            escaping=escaping,
            f_attract=_with_zero_up(f_a),
            f_uav=_with_zero_up(f_u),
            f_obstacle=_with_zero_up(f_o),
            escape_target=target,
        )
