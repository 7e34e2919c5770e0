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
    true_rows,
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
    n = p.shape[0]

    # Target: the strongest obstacle, else the strongest yielded-to UAV (head-on stall).
    has_obs = obs_best >= 0
    has_uav = (uav_best >= 0) & ~has_obs
    has_t = (has_obs | has_uav) & active
    # The target's repulsion, column by column: np.where on (N,) columns is several times
    # faster than on (N, 2) rows.
    ftx = np.where(has_obs, f_o[:, 0], np.where(has_uav, f_u[:, 0], 0.0))
    fty = np.where(has_obs, f_o[:, 1], np.where(has_uav, f_u[:, 1], 0.0))
    nt = np.sqrt(ftx * ftx + fty * fty)

    # Trigger 1: f_a and the target's repulsion (nearly) opposite.
    fax, fay = f_a[:, 0], f_a[:, 1]
    na = np.sqrt(fax * fax + fay * fay)
    cosang = (fax * ftx + fay * fty) / np.maximum(na * nt, EPS)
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

    # The side and the target's disk matter only where a UAV escapes now or kept a side
    # (else its side is 0 and its target none): rows R, usually a few of the fleet.
    r_ = true_rows(trig | (mem.side != 0))
    side_n = np.zeros(n, dtype=np.int64)
    target_n = np.full(n, NO_TARGET, dtype=np.int64)
    out_code = np.full(n, NO_TARGET, dtype=np.int64)
    out = f.copy()
    if r_.size:
        ho, hu = has_obs.take(r_), has_uav.take(r_)
        ub, p_r = uav_best.take(r_), take_rows(p, r_)
        ui = np.maximum(ub, 0)
        # Another UAV: the disk both danger radii span (it moves, so the tangent to its own
        # danger disk alone would graze it).
        cx = np.where(hu, p[:, 0].take(ui), 0.0)
        cy = np.where(hu, p[:, 1].take(ui), 0.0)
        radius = np.where(hu, UAV_ESCAPE_RADIUS_FACTOR * cfg.danger_radius_m + extra.take(ui),
                          0.0)
        ob = obs_best.take(r_)
        if geo.disk_r.size:
            # Circles are their own disks; a polygon's is its smallest enclosing circle.
            oi = np.maximum(ob, 0)
            cx = np.where(ho, geo.disk_c[:, 0].take(oi), cx)
            cy = np.where(ho, geo.disk_c[:, 1].take(oi), cy)
            radius = np.where(ho, geo.disk_r.take(oi), radius)
        tgt_code = np.where(ho, ob, np.where(hu, -2 - ub, NO_TARGET))
        # Sticky side: keep it while the same target has not been passed.
        to_t = stack_xy(cx - p_r[:, 0], cy - p_r[:, 1])
        to_g_r, d_goal_r, trig_r = take_rows(to_g, r_), d_goal.take(r_), trig.take(r_)
        passed = row_dot(to_t, to_g_r) <= 0.0
        side_r = mem.side.take(r_)
        keep = (side_r != 0) & (mem.target.take(r_) == tgt_code) & ~passed & has_t.take(r_)
        cross = to_t[:, 0] * to_g_r[:, 1] - to_t[:, 1] * to_g_r[:, 0]
        # Goal left of the line UAV->target: pass the target on its right, i.e. turn left.
        # Exactly collinear (|sin| <= 1e-6): the fixed right side.
        scale = np.maximum(row_norm(to_t) * np.maximum(d_goal_r, EPS), EPS)
        fresh_side = np.where(cross > 1e-6 * scale, SIDE_LEFT, SIDE_RIGHT)
        side = np.where(keep, side_r, fresh_side).astype(np.int64)
        held = keep | trig_r
        side_n[r_] = np.where(held, side, 0)
        target_n[r_] = np.where(held, tgt_code, NO_TARGET)
        sub = true_rows(trig_r)
        if sub.size:
            idx = r_.take(sub)
            out_code[idx] = tgt_code.take(sub)
            d_t = np.maximum(row_norm(take_rows(to_t, sub)), EPS)
            theta = np.arcsin(np.minimum(np.maximum(radius.take(sub) / d_t, 0.0), 1.0))
            phi = cfg.max_turn_rad
            omega = np.where(theta <= phi, theta, phi) * side.take(sub).astype(np.float64)
            fa_i, ft_i = take_rows(f_a, idx), stack_xy(ftx.take(idx), fty.take(idx))
            rotated = rotate_rows(fa_i, omega)
            # theta <= phi: f_i = f_a (rotated); theta > phi: f_i = f_a (rotated) + f_o. The
            # other kind of repulsion (UAVs for an obstacle target, obstacles for a UAV) stays.
            others = take_rows(f, idx) - fa_i - ft_i
            out[idx] = others + where_rows(theta <= phi, rotated, rotated + ft_i)
            st = idx[stalled[idx]]
            mem.window_t0[st] = t
            mem.window_dist[st] = d_goal[st]
    mem.side = side_n
    mem.target = target_n
    return out, trig, out_code
