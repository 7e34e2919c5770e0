"""Algorithm 2: local-minimum detection and the escape rotation of the direction of travel."""

from __future__ import annotations

import math

import numpy as np

from companion.apf.arrays import (
    EPS,
    NO_TARGET,
    BoolArray,
    FloatArray,
    IntArray,
    rotate_rows,
    row_dot,
    row_norm,
    stack_xy,
    take_rows,
    where_rows,
)
from companion.apf.data import Memory
from companion.apf.field import ObstacleField
from companion.config import PlannerConfig

SIDE_LEFT = 1  # counter-clockwise rotation
SIDE_RIGHT = -1  # clockwise: the fixed side when exactly collinear (as the rules of the air)
UAV_ESCAPE_RADIUS_FACTOR = 2.0  # a UAV target's disk spans both danger radii (it moves)


def escape(
    cfg: PlannerConfig,
    mem: Memory,
    t: float,
    geo: ObstacleField,
    p: FloatArray,
    to_g: FloatArray,
    ids: IntArray,
    f_a: FloatArray,
    f_u: FloatArray,
    f_o: FloatArray,
    f: FloatArray,
    active: BoolArray,
    uav_best: IntArray,
    obs_best: IntArray,
    obs_best_mag: FloatArray,
    extra: FloatArray,
    d_goal: FloatArray,
) -> tuple[FloatArray, BoolArray, IntArray]:
    """Detect local minima and rotate the direction of travel by omega (Algorithm 2)."""
    cos_tol = math.cos(math.radians(cfg.escape_tolerance_deg))
    na = row_norm(f_a)

    # Target: the strongest obstacle, else the strongest yielded-to UAV (head-on stall).
    has_obs = obs_best >= 0
    has_uav = (uav_best >= 0) & ~has_obs
    ui = np.maximum(uav_best, 0)
    # Another UAV: the disk both danger radii span (it moves, so the tangent to its own
    # danger disk alone would graze it).
    # Column by column: np.where on (N,) columns is several times faster than on (N, 2) rows.
    cx = np.where(has_uav, p[:, 0].take(ui), 0.0)
    cy = np.where(has_uav, p[:, 1].take(ui), 0.0)
    radius = np.where(has_uav, UAV_ESCAPE_RADIUS_FACTOR * cfg.danger_radius_m + extra.take(ui),
                      0.0)
    if geo.disk_r.size:
        # Circles are their own disks; a polygon's is its smallest enclosing circle.
        oi = np.maximum(obs_best, 0)
        cx = np.where(has_obs, geo.disk_c[:, 0].take(oi), cx)
        cy = np.where(has_obs, geo.disk_c[:, 1].take(oi), cy)
        radius = np.where(has_obs, geo.disk_r.take(oi), radius)
    f_t = stack_xy(np.where(has_obs, f_o[:, 0], np.where(has_uav, f_u[:, 0], 0.0)),
                   np.where(has_obs, f_o[:, 1], np.where(has_uav, f_u[:, 1], 0.0)))
    tgt_code = np.where(has_obs, obs_best, np.where(has_uav, -2 - uav_best, NO_TARGET))
    has_t = (has_obs | has_uav) & active
    nt = row_norm(f_t)

    # Trigger 1: f_a and the target's repulsion (nearly) opposite.
    cosang = row_dot(f_a, f_t) / np.maximum(na * nt, EPS)
    opposite = has_t & (nt > EPS) & (cosang <= -cos_tol)
    # Trigger 2: a (nearly) zero resultant away from the goal.
    weak = has_t & (row_norm(f) < cfg.escape_min_resultant_mps) & (d_goal > cfg.goal_radius_m / 5)
    # Trigger 3: no progress over the stall window while something repels.
    stalled = (
        has_t
        & (t - mem.window_t0 >= cfg.stall_window_s)
        & (mem.window_dist - d_goal < cfg.stall_min_progress_m)
    )
    trig = opposite | weak | stalled
    # The stall detector also asks the global guide for a new route from here.
    mem.need_route |= stalled

    # Sticky side: keep it while the same target has not been passed.
    to_t = stack_xy(cx - p[:, 0], cy - p[:, 1])
    passed = row_dot(to_t, to_g) <= 0.0
    keep = (mem.side != 0) & (mem.target == tgt_code) & ~passed & has_t
    cross = to_t[:, 0] * to_g[:, 1] - to_t[:, 1] * to_g[:, 0]
    # Goal left of the line UAV->target: pass the target on its right, i.e. turn left.
    # Exactly collinear (|sin| <= 1e-6): the fixed right side.
    scale = np.maximum(row_norm(to_t) * np.maximum(d_goal, EPS), EPS)
    fresh_side = np.where(cross > 1e-6 * scale, SIDE_LEFT, SIDE_RIGHT)
    side = np.where(keep, mem.side, fresh_side).astype(np.int64)
    mem.side = np.where(keep | trig, side, 0)
    mem.target = np.where(keep | trig, tgt_code, NO_TARGET)

    out = f.copy()
    idx = np.nonzero(trig)[0]
    if idx.size:
        d_t = np.maximum(row_norm(take_rows(to_t, idx)), EPS)
        theta = np.arcsin(np.minimum(np.maximum(radius[idx] / d_t, 0.0), 1.0))
        phi = cfg.max_turn_rad
        omega = np.where(theta <= phi, theta, phi) * side[idx].astype(np.float64)
        fa_i, ft_i = take_rows(f_a, idx), take_rows(f_t, idx)
        rotated = rotate_rows(fa_i, omega)
        # theta <= phi: f_i = f_a (rotated); theta > phi: f_i = f_a (rotated) + f_o. The
        # other kind of repulsion (UAVs for an obstacle target, obstacles for a UAV) stays.
        others = take_rows(f, idx) - fa_i - ft_i
        out[idx] = others + where_rows(theta <= phi, rotated, rotated + ft_i)
        mem.window_t0[idx[stalled[idx]]] = t
        mem.window_dist[idx[stalled[idx]]] = d_goal[idx[stalled[idx]]]
    return out, trig, np.where(trig, tgt_code, NO_TARGET)
