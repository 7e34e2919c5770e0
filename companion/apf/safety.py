"""Force to velocity: the stopping-distance safety filter, the spec's shaping and the brake."""

from __future__ import annotations

import math

import numpy as np

from companion.apf.arrays import (
    EPS,
    BoolArray,
    FloatArray,
    IntArray,
    any_true,
    cap_norm,
    join,
    row_norm,
    scale_rows,
    stack_xy,
    take_rows,
    true_rows,
    where_rows,
)
from companion.apf.obstacles import ObstaclePairs, TrafficPairs
from companion.apf.pairs import Pairs
from companion.config import PlannerConfig

Constraint = tuple[IntArray, FloatArray, FloatArray]  # rows, unit normal to me, allowed m/s


# Below this |f| (m/s) the heading is taken from the angle of f: its square may underflow.
TINY_RESULTANT_MPS = 1e-150
# A UAV with this many allowances binding at once has its resultant scaled down to v_max
# before the trims: they are summed, each blind to the others (docs/tuning.md).
SLIDE_SEVERAL = 2


def slide(f: FloatArray, constraint: Constraint, v_max: float | None) -> FloatArray:
    """``f`` with each closing component above its allowance taken off (m/s, ENU).

    The stopping-distance filter caps the speed along the heading, so a UAV whose resultant
    points even slightly into a neighbour it may not close on stops dead, and two such UAVs
    face each other for good (dense 159 in docs/benchmarks.md). Trimmed here first, the
    resultant keeps its part along the hazard: the UAV slides aside. The cap that follows in
    shape_velocity still bounds every approach, so this never lets a UAV closer than the filter
    does. ``v_max`` (m/s), if given, is the speed a UAV with SLIDE_SEVERAL allowances binding
    is scaled down to first.
    """
    rows, nrm, allow = constraint
    fr = take_rows(f, rows)
    inward = -(fr[:, 0] * nrm[:, 0] + fr[:, 1] * nrm[:, 1])  # m/s towards the hazard
    over = true_rows(inward > allow)
    if not over.size:
        return f
    out = f.copy()
    # A tight pair's push is capped at 100 m/s, not at what the vehicle flies: trimmed at
    # that size by several allowances (m/s) at once, the sum of the trims can swing the
    # resultant into a third hazard it may not close on at all (crowded 18), so there it is
    # trimmed at v_max. One trim alone leaves the part along the hazard whole, as it should.
    if v_max is not None:
        several = true_rows(np.bincount(rows[over], minlength=f.shape[0]) >= SLIDE_SEVERAL)
        if several.size:
            out[several] = cap_norm(take_rows(f, several), v_max)
            is_several = np.zeros(f.shape[0], dtype=bool)
            is_several[several] = True
            # Only the constraints of the rows scaled down change.
            redo = true_rows(is_several.take(rows))
            fr_r, nrm_r = take_rows(out, rows.take(redo)), take_rows(nrm, redo)
            inward[redo] = -(fr_r[:, 0] * nrm_r[:, 0] + fr_r[:, 1] * nrm_r[:, 1])
            over = true_rows(inward > allow)
    # Only the constraints that bind: usually a few of the many rows in range. Column by
    # column, each sum in the same order as one 2-D add.at (the same values, faster).
    r_over, excess = rows.take(over), inward.take(over) - allow.take(over)
    n_over = take_rows(nrm, over)
    np.add.at(out[:, 0], r_over, excess * n_over[:, 0])
    np.add.at(out[:, 1], r_over, excess * n_over[:, 1])
    return out


def shape_velocity(
    cfg: PlannerConfig,
    f: FloatArray,
    d_goal: FloatArray,
    prev: FloatArray,
    vel: FloatArray,
    had_cmd: BoolArray,
    dt_s: float,
    repelled: BoolArray,
    limit: Constraint | None = None,
) -> FloatArray:
    """Speed clamp, turn-rate limit phi*dt, then acceleration limit a*dt (spec, 1-4)."""
    # Vehicles we did not command last tick start from what they are doing now.
    base = where_rows(had_cmd, prev, vel)
    fx, fy, bx, by = f[:, 0], f[:, 1], base[:, 0], base[:, 1]
    speed = np.sqrt(fx * fx + fy * fy)
    s_prev = np.sqrt(bx * bx + by * by)
    lo = np.where(d_goal <= cfg.goal_radius_m, 0.0, cfg.min_speed_mps)
    if cfg.floor_in_free_flight_only:
        # Pushed by a neighbour or an obstacle, a multirotor may slow below v_min.
        lo = np.where(repelled, 0.0, lo)
    # Headings as unit vectors, not angles: the same turn at a third of the cost (no atan2,
    # cos or sin per row). Where |f| is zero or underflows, the angle decides as before
    # (atan2(0, 0) = 0: east), on those rows only.
    small = speed < TINY_RESULTANT_MPS
    inv_f = 1.0 / np.where(small, 1.0, speed)
    ux, uy = fx * inv_f, fy * inv_f
    if any_true(small):
        h_small = np.arctan2(fy[small], fx[small])
        ux[small], uy[small] = np.cos(h_small), np.sin(h_small)
    moving = s_prev > 0.1
    inv_b = 1.0 / np.where(moving, s_prev, 1.0)
    px, py = bx * inv_b, by * inv_b
    max_dh = cfg.max_turn_rad * dt_s
    hx, hy = ux, uy
    if max_dh < math.pi:
        # Beyond phi*dt off the present heading: turn phi*dt towards the resultant (of two
        # exact opposites, clockwise, as the wrapped angle -pi did).
        cos_dh = px * ux + py * uy
        clamp = moving & (cos_dh < math.cos(max_dh))
        if any_true(clamp):
            sin_turn = np.where(px * uy - py * ux > 0.0, math.sin(max_dh), -math.sin(max_dh))
            c = math.cos(max_dh)
            hx = np.where(clamp, px * c - py * sin_turn, ux)
            hy = np.where(clamp, px * sin_turn + py * c, uy)
    # A multirotor brakes rather than cruising on while it turns towards a resultant far
    # off its heading: the speed is |f| projected on the new heading, and the floor v_min
    # is released beyond brake_angle (a departure from the paper's fixed-wing-like range).
    cos_err = ux * hx + uy * hy
    proj = np.maximum(fx * hx + fy * hy, 0.0)
    lo = np.where(cos_err < math.cos(math.radians(cfg.brake_angle_deg)), 0.0, lo)
    s_des = np.minimum(np.maximum(proj, lo), cfg.max_speed_mps)
    hv = stack_xy(hx, hy)
    if limit is not None:
        s_des = np.minimum(s_des, speed_cap(hv, limit))
    cand = scale_rows(hv, s_des)
    dv = cand - base
    ndv = row_norm(dv)
    lim = cfg.max_accel_mps2 * dt_s
    out: FloatArray = base + scale_rows(dv, np.where(ndv > lim, lim / np.maximum(ndv, EPS), 1.0))
    # Only a measured start above v_max can leave the ball; the bound is absolute.
    return cap_norm(out, cfg.max_speed_mps)


def speed_limits(
    cfg: PlannerConfig, vel: FloatArray, active: BoolArray, obs_pairs: ObstaclePairs | None,
    traffic_pairs: TrafficPairs | None, pr: Pairs | None, hold: FloatArray | None,
) -> Constraint | None:
    """Constraints (rows, normal, allowance) of the stopping-distance safety filter.

    The pairs are this tick's from the force terms, ``hold`` is FleetInput.hold_s. Only
    constraints that can bind are kept: an allowance at or above v_max never lowers a speed
    that is clamped to v_max anyway.
    """
    dec = cfg.safety_decel_mps2
    rows: list[IntArray] = []
    nrms: list[FloatArray] = []
    allows: list[FloatArray] = []
    if obs_pairs is not None:
        # Every obstacle in range, not only the strongest: a UAV squeezed between two
        # obstacles must not be let into the second.
        i, clr, nrm_o = obs_pairs
        # The vehicle lags its command: what it will still fly towards the hazard before
        # it answers comes off the gap.
        vi = take_rows(vel, i)
        lag = np.maximum(-(vi[:, 0] * nrm_o[:, 0] + vi[:, 1] * nrm_o[:, 1]), 0.0)
        clearance = clr - cfg.safety_margin_m - lag * cfg.safety_lag_s
        allow = stop_speed(clearance, dec, hold, i)
        sel = true_rows((allow < cfg.max_speed_mps) & active.take(i))
        rows.append(i.take(sel))
        nrms.append(take_rows(nrm_o, sel))
        allows.append(allow.take(sel))
    if traffic_pairs is not None:
        # The predicted protection volume of an aircraft is kept out of as an obstacle's
        # danger disk is; its front end comes towards us at the aircraft's speed.
        i, clr, nrm_t, approach = traffic_pairs
        vi = take_rows(vel, i)
        lag = np.maximum(-(vi[:, 0] * nrm_t[:, 0] + vi[:, 1] * nrm_t[:, 1]), 0.0)
        clearance = clr - cfg.safety_margin_m - lag * cfg.safety_lag_s
        allow = np.maximum(stop_speed(clearance, dec, hold, i) - approach, 0.0)
        sel = true_rows((allow < cfg.max_speed_mps) & active[i])
        rows.append(i[sel])
        nrms.append(take_rows(nrm_t, sel))
        allows.append(allow[sel])
    if pr is not None and pr.a.size:
        gap = pr.d - pr.r - cfg.safety_margin_m - pr.closing * cfg.safety_lag_s
        room = stop_speed(gap, dec, hold, pr.a, pr.b)
        # Both yield: each takes half of the room.
        share = np.where(pr.a_yields & pr.b_yields, 0.5, 1.0) * room
        sides: tuple[tuple[IntArray, IntArray, float, BoolArray], ...] = (
            (pr.a, pr.b, 1.0, pr.a_yields),
            (pr.b, pr.a, -1.0, pr.b_yields),
        )
        for me, other, sign, yields in sides:
            act_me = active.take(me)
            sel = true_rows(yields & act_me)
            nrm = sign * take_rows(pr.unit, sel)  # points from the other towards me
            # The other's own approach speed uses up part of the allowed closing speed.
            vo = take_rows(vel, other.take(sel))
            other_in = vo[:, 0] * nrm[:, 0] + vo[:, 1] * nrm[:, 1]
            allow = np.maximum(share.take(sel) - np.maximum(other_in, 0.0), 0.0)
            bind = true_rows(allow < cfg.max_speed_mps)
            rows.append(me.take(sel.take(bind)))
            nrms.append(take_rows(nrm, bind))
            allows.append(allow.take(bind))
            if cfg.safety_non_yielders:
                # Algorithm 1 lets the non-yielder fly on as if the other were not there;
                # as a last resort it is still held to the whole stopping room, so that a
                # yielder that cannot get away (boxed in, slower) is not run into.
                # Only the binding ones: most of the pairs in range are further apart.
                sel = true_rows(~yields & act_me & (room < cfg.max_speed_mps))
                rows.append(me.take(sel))
                nrms.append(sign * take_rows(pr.unit, sel))
                allows.append(room.take(sel))
    if not rows:
        return None
    return join(rows), join(nrms), join(allows)


def stop_speed(gap: FloatArray, dec: float, hold: FloatArray | None, *rows: IntArray) -> FloatArray:
    """Speed from which ``gap`` metres are enough to stop: v^2 / 2a, plus v h if held.

    h, the longest hold of ``rows`` (FleetInput.hold_s), is what the autopilot flies on
    before braking if this command is the last it hears: v h + v^2 / 2a <= gap.
    """
    g = np.maximum(gap, 0.0)
    if hold is None:
        return np.sqrt(2.0 * dec * g)
    h = np.max([hold[r] for r in rows], axis=0)
    ah = dec * h
    out: FloatArray = np.sqrt(ah * ah + 2.0 * dec * g) - ah
    return out


def speed_cap(heading: FloatArray, constraint: Constraint) -> FloatArray:
    """Largest speed along ``heading`` keeping every approach within its stopping distance."""
    rows, nrm, allow = constraint
    cap = np.full(heading.shape[0], np.inf)
    h = take_rows(heading, rows)
    inward = -(h[:, 0] * nrm[:, 0] + h[:, 1] * nrm[:, 1])  # speed fraction towards it
    closing = true_rows(inward > 1e-6)
    np.minimum.at(cap, rows.take(closing), allow.take(closing) / inward.take(closing))
    return cap


def brake(cfg: PlannerConfig, prev: FloatArray, dt_s: float) -> FloatArray:
    """Hold on arrival: decelerate to zero within the acceleration limit."""
    s = row_norm(prev)
    lim = cfg.max_accel_mps2 * dt_s
    out: FloatArray = scale_rows(prev, np.where(s > lim, 1.0 - lim / np.maximum(s, EPS), 0.0))
    return out
