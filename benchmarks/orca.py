"""ORCA (RVO2 via the optional ``pyrvo`` package) flying our vehicle model, for the baselines.

ORCA gets what the planner gets: the same PointMassFleet and limits, the same goals, the same
tick, the same attraction law as preferred velocity, and its new velocity goes through the same
turn-rate and acceleration shaping as the planner's output. Obstacles are convex polygons that
contain the danger disks; polygon obstacles are given as they are (counter-clockwise) and the
fence as a boundary (its vertices clockwise, RVO2's convention for an enclosing obstacle).
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import PlannerConfig
from companion.geometry.shapes import Shapes, fence_ring, ring_ccw
from companion.planner import Obstacles, attraction
from companion.report import Tracks, compute_report
from companion.scenario import Scenario
from companion.simulate import RECORD_EVERY_S, SETTLE_AFTER_ARRIVAL_S
from sitl_stub.kinematics import PointMassFleet, VehicleModel

FloatArray = NDArray[np.float64]

POLYGON_SIDES = 16


@dataclass(frozen=True)
class OrcaParams:
    """RVO2 agent parameters; the safety margins are added to r_u / 2 and to each r_o."""

    time_horizon_s: float = 5.0  # 50 m of look-ahead at v_max = 10 m/s
    time_horizon_obst_s: float = 5.0
    max_neighbors: int = 10
    uav_margin_m: float = 2.5  # agent radius r_u / 2 + this: collision distance 20 m, r_u = 15 m
    obstacle_margin_m: float = 2.5


def load_pyrvo() -> Any | None:
    """The ``pyrvo`` module, or None when the optional extra is not installed."""
    try:
        return importlib.import_module("pyrvo")
    except ImportError:
        return None


def available() -> bool:
    """True when ORCA figures can be produced."""
    return load_pyrvo() is not None


def polygon(center: FloatArray, radius: float, sides: int = POLYGON_SIDES) -> list[list[float]]:
    """Counter-clockwise vertices of a regular polygon circumscribing the disk (RVO2's order)."""
    r = radius / math.cos(math.pi / sides)  # the polygon's edges touch the disk from outside
    ang = np.arange(sides) * 2 * math.pi / sides
    return [[float(center[0] + r * math.cos(a)), float(center[1] + r * math.sin(a))] for a in ang]


def make_simulator(
    rvo: Any, cfg: PlannerConfig, params: OrcaParams, pos: FloatArray, vel: FloatArray,
    obstacles: Obstacles, dt_s: float, shapes: Shapes | None = None,
) -> Any:
    """An RVOSimulator with one agent per row of ``pos`` (N, 2) and the obstacles as polygons."""
    radius = cfg.danger_radius_m / 2 + params.uav_margin_m
    sim = rvo.RVOSimulator(
        dt_s,
        cfg.danger_radius_m + cfg.warning_band_m,  # the same sensing range as the APF
        params.max_neighbors,
        params.time_horizon_s,
        params.time_horizon_obst_s,
        radius,
        cfg.max_speed_mps,
    )
    for p, v in zip(pos, vel, strict=True):
        a = sim.add_agent([float(p[0]), float(p[1])])
        sim.set_agent_velocity(a, [float(v[0]), float(v[1])])
    for c, r in zip(obstacles.centers, obstacles.radii, strict=True):
        sim.add_obstacle(polygon(c, float(r) + params.obstacle_margin_m))
    added = obstacles.m
    if shapes is not None:
        for v in shapes.polygons:
            sim.add_obstacle(ring_ccw(v).tolist())
            added += 1
        if shapes.fence is not None:
            sim.add_obstacle(fence_ring(shapes.fence)[::-1].tolist())
            added += 1
    if added:
        sim.process_obstacles()
    return sim


def shape(v_new: FloatArray, prev: FloatArray, cfg: PlannerConfig, dt_s: float) -> FloatArray:
    """ORCA's velocity through the planner's limits: speed <= v_max, turn <= phi dt, |dv| <= a dt."""
    speed = np.minimum(np.hypot(v_new[:, 0], v_new[:, 1]), cfg.max_speed_mps)
    h_des = np.arctan2(v_new[:, 1], v_new[:, 0])
    h_prev = np.arctan2(prev[:, 1], prev[:, 0])
    dh = (h_des - h_prev + math.pi) % (2 * math.pi) - math.pi
    max_dh = cfg.max_turn_rad * dt_s
    moving = np.hypot(prev[:, 0], prev[:, 1]) > 0.1
    h = np.where(moving, h_prev + np.clip(dh, -max_dh, max_dh), h_des)
    cand = np.column_stack([np.cos(h), np.sin(h)]) * speed[:, None]
    dv = cand - prev
    ndv = np.hypot(dv[:, 0], dv[:, 1])
    lim = cfg.max_accel_mps2 * dt_s
    out: FloatArray = prev + dv * np.where(ndv > lim, lim / np.maximum(ndv, 1e-12), 1.0)[:, None]
    return out


def simulate_orca(
    sc: Scenario,
    cfg: PlannerConfig,
    duration_s: float,
    step_s: float,
    *,
    params: OrcaParams | None = None,
    model: VehicleModel | None = None,
) -> tuple[Tracks, dict[str, Any]]:
    """Fly ``sc`` with ORCA at the planner's tick; return the tracks and compute_report's report."""
    rvo = load_pyrvo()
    if rvo is None:
        raise RuntimeError("ORCA needs the optional pyrvo package: pip install --no-deps pyrvo")
    params = params or OrcaParams()
    n = sc.ids.shape[0]
    fleet = PointMassFleet(sc.starts.copy(), model)
    tick = 1.0 / cfg.tick_rate_hz
    steps_per_tick = max(1, round(tick / step_s))
    dt = tick / steps_per_tick
    record_every = max(1, round(RECORD_EVERY_S / dt))
    sim = make_simulator(rvo, cfg, params, fleet.pos[:, :2], fleet.vel[:, :2], sc.obstacles, tick,
                         sc.shapes)
    v_cmd = np.zeros((n, 3))
    arrived = np.zeros(n, dtype=bool)
    times: list[float] = [0.0]
    samples: list[FloatArray] = [fleet.pos.copy()]
    total_steps = round(duration_s / dt)
    settle_steps = round(SETTLE_AFTER_ARRIVAL_S / dt)
    all_arrived_at: int | None = None
    tol = cfg.arrival_tolerance_m
    for k in range(total_steps):
        t = k * dt
        if k % steps_per_tick == 0:
            p = fleet.pos[:, :2]
            d_goal = np.hypot(*(sc.goals[:, :2] - p).T)
            # The planner's arrival rule, hysteresis included, so both stop the same way.
            arrived = (d_goal <= tol) | (arrived & (d_goal <= 2.0 * tol))
            ctrl = sc.depart_s <= t
            pref = attraction(cfg, p, sc.goals[:, :2])
            pref[arrived | ~ctrl] = 0.0
            for i in range(n):
                sim.set_agent_position(i, [float(p[i, 0]), float(p[i, 1])])
                sim.set_agent_velocity(i, [float(fleet.vel[i, 0]), float(fleet.vel[i, 1])])
                sim.set_agent_pref_velocity(i, [float(pref[i, 0]), float(pref[i, 1])])
            sim.do_step()
            v_new = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)]).reshape(n, 2)
            v_h = shape(v_new, v_cmd[:, :2], cfg, tick)
            vz = np.clip(cfg.vertical_gain_per_s * (sc.goals[:, 2] - fleet.pos[:, 2]),
                         -cfg.max_climb_mps, cfg.max_climb_mps)
            v_cmd = np.column_stack([v_h, vz])
            v_cmd[~ctrl] = 0.0
            if arrived.all() and t >= sc.depart_s.max(initial=0.0):
                all_arrived_at = k if all_arrived_at is None else all_arrived_at
            else:
                all_arrived_at = None
        fleet.step(v_cmd, dt)
        if (k + 1) % record_every == 0:
            times.append((k + 1) * dt)
            samples.append(fleet.pos.copy())
        if all_arrived_at is not None and k - all_arrived_at >= settle_steps:
            break
    tracks = Tracks(np.array(times), np.stack(samples), sc.ids, sc.starts, sc.goals)
    return tracks, compute_report(tracks, cfg, sc.obstacles, shapes=sc.shapes)
