"""UAV-UAV repulsion: Algorithm 1's right of way, the overdue rule, the predictive push."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.apf.arrays import (
    EPS,
    NO_TARGET,
    SPREAD_BELOW_M,
    BoolArray,
    FloatArray,
    IntArray,
    any_true,
    argmax_per_row,
    div_rows,
    row_dot,
    row_norm,
    scale_rows,
    take_rows,
    true_rows,
    unit_or_spread,
)
from companion.apf.data import Memory
from companion.apf.giveway import combined_change, inside_obstacle, smallest_change
from companion.apf.neighbours import Candidates
from companion.apf.push import ClassicPush
from companion.apf.settling import near_goals_unsettled
from companion.config import PlannerConfig

PREDICT_HORIZON_S = 10.0  # closest approaches further ahead than this are taken at 10 s
OVERDUE_TIE_S = 1.0  # overdue within this of each other: Algorithm 1 decides
OVERDUE_GOAL_RADII = 2.0  # no UAV nearer its goal than this many r_g is raised overdue
OVERDUE_PROGRESS_M = 1.0  # nearer than the best so far by this much is progress (overdue guard)
GIVE_WAY_GOAL_RADII = 2.0  # within this many r_g of its goal a UAV is settling (goal_give_way)


@dataclass(frozen=True)
class Pairs:
    """This tick's neighbour pairs (rows a, b), unit vectors b -> a, and who yields."""

    a: IntArray
    b: IntArray
    unit: FloatArray
    d: FloatArray
    r: FloatArray
    a_yields: BoolArray
    b_yields: BoolArray
    closing: FloatArray  # closing speed along unit (m/s, >= 0)


@dataclass(frozen=True)
class GiveWay:
    """Per row (N, 2): the velocity changes of the give-way, and the push they stand in for."""

    change: FloatArray  # one change of velocity per row meeting its sides (m/s), added to f
    giving: BoolArray  # rows with a change this tick
    rows: IntArray  # each side's row: the a sides of the pairs ts, then their b sides
    ts: IntArray  # the give-way's pairs among all pairs
    classic: ClassicPush  # the classic push of every pair, computed for the pairs asked for

    def push(self, where: BoolArray) -> FloatArray:
        """The classic push of the same pairs on the rows ``where``: flown where the change is refused.

        Rows outside ``where`` are zero: only the refused rows' sides are summed.
        """
        n = self.change.shape[0]
        out = np.zeros((n, 2))
        side = true_rows(where.take(self.rows))
        k = self.ts.size
        on_a = side < k
        tp = self.ts.take(np.where(on_a, side, side - k))
        push_a, wa, wb = self.classic.at(tp)
        w = np.where(on_a, wa, -wb)
        r = self.rows.take(side)
        # Column by column, each row's sides in the order of a 2-D sum (a's, then b's).
        out[:, 0] = np.bincount(r, weights=push_a[:, 0] * w, minlength=n)
        out[:, 1] = np.bincount(r, weights=push_a[:, 1] * w, minlength=n)
        return out


def overdue_times(
    cfg: PlannerConfig, mem: Memory, t: float, d_route: FloatArray, active: BoolArray
) -> FloatArray | None:
    """How long each vehicle has been without progress, if that is ``overdue_after_s`` or more.

    Without it, Algorithm 1 can starve one UAV in a crowd: every neighbour it yields to has
    flown further, so it yields to the next one too (docs/tuning.md, "overdue"). The flag
    holds until the UAV is ``overdue_release_m`` nearer than its best when it was raised.
    """
    if cfg.overdue_after_s <= 0.0:
        return None
    # best_d is a ratchet that moves in steps of OVERDUE_PROGRESS_M (a tick's progress is
    # smaller than that at cruise speed), so creeping nearer still counts as progress.
    better = (d_route <= mem.best_d - OVERDUE_PROGRESS_M) | ~active
    mem.best_d[better] = d_route[better]
    mem.best_t[better] = t
    # Not near the goal: there the right of way at the goals decides (settle_right_of_way).
    raise_ = (active & ~mem.overdue & (t - mem.best_t >= cfg.overdue_after_s)
              & (d_route > OVERDUE_GOAL_RADII * cfg.goal_radius_m))
    if any_true(raise_):
        mem.overdue[raise_] = True
        mem.release_d[raise_] = mem.best_d[raise_] - cfg.overdue_release_m
        mem.overdue_t[raise_] = t
    released = mem.overdue & ~(active & (d_route > mem.release_d))
    if any_true(released):
        mem.overdue[released] = False
        mem.best_t[released] = t
    if not any_true(mem.overdue):
        return None
    out: FloatArray = np.where(mem.overdue, t - mem.overdue_t + cfg.overdue_after_s, 0.0)
    return out


def uav_forces(
    cfg: PlannerConfig,
    cand: Candidates,
    p: FloatArray,
    ids: IntArray,
    travelled: FloatArray,
    active: BoolArray,
    extra: FloatArray,
    vel: FloatArray | None = None,
    d_goal: FloatArray | None = None,
    holding: BoolArray | None = None,
    settled: BoolArray | None = None,
    z: FloatArray | None = None,
    overdue: FloatArray | None = None,
    v_pref: FloatArray | None = None,
) -> tuple[FloatArray, BoolArray, IntArray, Pairs | None, GiveWay | None]:
    """Sum of f_ij over neighbours per Algorithm 1; also each vehicle's strongest neighbour.

    Pairs further apart in height than the vertical danger and warning bands (``z``, ENU
    up) do not repel: they pass over each other. With ``velocity_yield`` and ``v_pref`` (the
    preferred velocities, m/s), pairs in transit that are not tight give way by the smallest
    change of velocity instead (companion.apf.giveway): the returned GiveWay, not in f.
    """
    n = p.shape[0]
    f = np.zeros((n, 2))
    yielding = np.zeros(n, dtype=bool)
    best = np.full(n, NO_TARGET, dtype=np.int64)
    if n < 2 or cand.a.size == 0:
        return f, yielding, best, None, None
    a, b = cand.a, cand.b
    delta = take_rows(p, a) - take_rows(p, b)
    d2 = delta[:, 0] * delta[:, 0] + delta[:, 1] * delta[:, 1]
    if any_true(extra):
        r = cfg.danger_radius_m + np.maximum(extra.take(a), extra.take(b))
        lim = np.minimum(r + cfg.warning_band_m, cfg.communication_range_m)
        sel = true_rows(d2 <= lim * lim)
        r = r.take(sel)
    else:
        lim_s = min(cfg.danger_radius_m + cfg.warning_band_m, cfg.communication_range_m)
        sel = true_rows(d2 <= lim_s * lim_s)
        r = np.full(sel.shape[0], cfg.danger_radius_m)
    a, b = a.take(sel), b.take(sel)
    band_z = cfg.vertical_danger_band_m + cfg.vertical_warning_band_m
    # Every pair level when the whole fleet is within the band in height (one flight level).
    if z is not None and sel.size and float(z.max()) - float(z.min()) >= band_z:
        dz = np.abs(z.take(a) - z.take(b))
        level = true_rows(dz < band_z)
        if level.size < sel.size:
            sel, r, a, b = sel.take(level), r.take(level), a.take(level), b.take(level)
    delta, d = take_rows(delta, sel), np.sqrt(d2.take(sel))
    # Which of each pair has the lower id: with ids rising along the rows, the lower row.
    if n > 1 and bool((ids[1:] > ids[:-1]).all()) and not any_true(d < SPREAD_BELOW_M):
        lower_a = a < b
        unit = div_rows(delta, np.maximum(d, EPS))
    else:
        id_a, id_b = ids.take(a), ids.take(b)
        lower_a = id_a < id_b
        unit = unit_or_spread(delta, d, (id_a, id_b))
    # Per row, within 2 r_g of its goal (settling): per pair only where some row is.
    settle_r = GIVE_WAY_GOAL_RADII * cfg.goal_radius_m
    near_goal = None if d_goal is None else d_goal <= settle_r
    if near_goal is not None and not any_true(near_goal):
        near_goal = None
    pair_settled: BoolArray | None = None
    if settled is not None and any_true(settled):
        pair_settled = settled.take(a) | settled.take(b)

    # Tight: too close already, or the closest approach at current velocities is inside
    # r_u and too soon for one UAV to clear alone.
    tight_m: FloatArray | None = None
    if cfg.goal_give_way and near_goal is not None and cfg.mutual_yield_distance_m > 0.0:
        # Settling on goals perhaps 40 m apart, a pair is tight only within r plus a
        # margin (companion.apf.settling).
        settling = near_goals_unsettled(near_goal, a, b, pair_settled)
        if any_true(settling):
            tight_m = np.where(settling, np.minimum(r + cfg.goal_tight_margin_m,
                                                    cfg.mutual_yield_distance_m),
                               cfg.mutual_yield_distance_m)
    tight = d < (cfg.mutual_yield_distance_m if tight_m is None else tight_m)
    vel = np.zeros((n, 2)) if vel is None else vel
    dv = take_rows(vel, a) - take_rows(vel, b)
    vv = row_dot(dv, dv)
    t_cpa = -row_dot(delta, dv) / np.maximum(vv, EPS)
    miss = delta + scale_rows(dv, np.minimum(np.maximum(t_cpa, 0.0), PREDICT_HORIZON_S))
    if cfg.mutual_yield_time_s > 0.0:
        tight |= (t_cpa > 0.0) & (t_cpa < cfg.mutual_yield_time_s) & (row_dot(miss, miss) < r * r)

    # Algorithm 1: the UAV with the shorter travelled distance yields; ties (within
    # yield_tie_m) go to the lower system id; a vehicle that cannot act never yields.
    act_a, act_b = active.take(a), active.take(b)
    ds = travelled.take(a) - travelled.take(b)
    tie = np.abs(ds) <= cfg.yield_tie_m
    a_first = np.where(tie, lower_a, ds < 0.0)
    if overdue is not None:
        # An overdue UAV goes before one that is not, and of two the one overdue longer
        # (Algorithm 1 decides between equals: within OVERDUE_TIE_S).
        dw = overdue.take(a) - overdue.take(b)
        odd = np.abs(dw) > OVERDUE_TIE_S
        a_first = np.where(odd, dw < 0.0, a_first)
    if cfg.yield_rule == "symmetric":
        a_yields = np.ones(d.shape, dtype=bool)
        b_yields = np.ones(d.shape, dtype=bool)
    else:
        a_yields = a_first.copy()
        b_yields = ~a_first
        # If the chosen one cannot act (arrived, stale, pilot in control), the other must.
        a_yields |= b_yields & ~act_b
        b_yields |= a_yields & ~act_a
        if cfg.mutual_yield_distance_m > 0.0 or cfg.mutual_yield_time_s > 0.0:
            a_yields |= tight
            b_yields |= tight
    movable = active
    both = None
    if cfg.settle_right_of_way and pair_settled is not None and d_goal is not None:
        # Right of way among UAVs at their goals (docs/tuning.md): a UAV still coming to
        # its goal goes before one that has settled on its own (arrived there once), and
        # of two settled UAVs the one further from its goal goes first. The other steps
        # aside within the tight distance only, even when tight (the safety filter keeps
        # the gap), and its goal's attraction brings it back. Settling is for good, so a
        # settled UAV never blocks one still coming, and the settled UAV with the most
        # left to fly always makes progress: a grid of goals fills up instead of locking.
        assert settled is not None
        both = pair_settled & (movable | settled)[a] & (movable | settled)[b]
        if any_true(both):
            assert d_goal is not None
            dd = d_goal.take(a) - d_goal.take(b)
            a_near = np.where(np.abs(dd) <= cfg.yield_tie_m, lower_a, dd < 0.0)
            # Unsettled before settled; between settled ones, further from the goal first.
            a_gives = np.where(settled.take(a) & ~settled.take(b), True,
                               np.where(settled.take(b) & ~settled.take(a), False, a_near))
            a_yields = np.where(both, a_gives, a_yields)
            b_yields = np.where(both, ~a_gives, b_yields)
            a_first = np.where(both, a_gives, a_first)
            movable = active | settled
        else:
            both = None
    if both is None:
        a_yields &= act_a
        b_yields &= act_b
    else:
        a_yields &= movable.take(a)
        b_yields &= movable.take(b)
    if holding is not None and not any_true(holding):
        holding = None
    closing = np.maximum(-row_dot(dv, unit), 0.0)
    pairs = Pairs(a, b, unit, d, r, a_yields, b_yields, closing)
    classic = ClassicPush(cfg, a, b, unit, d, r, any_true(extra), tight, a_yields, b_yields,
                          a_first, vel, dv, vv, t_cpa, miss, d_goal, settle_r, holding, settled,
                          both)
    m = a.shape[0]
    transit: BoolArray | None = None
    if cfg.velocity_yield and v_pref is not None:
        # Two UAVs not settled and not tight: the yielder's velocity change replaces the
        # push. Without goal_give_way, near a goal the settling rules decide (right of way,
        # goal fade): not a give-way.
        transit = ~tight & act_a & act_b
        if pair_settled is not None:
            transit &= ~pair_settled
        if d_goal is not None and not cfg.goal_give_way:
            far = d_goal > settle_r
            transit &= far.take(a) & far.take(b)
    # The push of the pairs not giving way by a change; a give-way's pairs carry none here
    # (GiveWay.push has theirs where the change is refused).
    own = np.arange(m) if transit is None else true_rows(~transit)
    push_o, wa_o, wb_o = classic.at(own)
    wa, wb = np.zeros(m), np.zeros(m)
    wa[own], wb[own] = wa_o, wb_o
    # Only the sides that push (w > 0; every weight is >= 0): in transit most carry none, and
    # a zero adds nothing to a row's sum. Each row's sides in the order a's, then b's.
    w_o = np.concatenate([wa_o, wb_o])
    push = true_rows(w_o > 0.0)
    if push.size:
        mo = own.shape[0]
        on_b = push >= mo
        k = np.where(on_b, push - mo, push)
        wp = np.where(on_b, -w_o.take(push), w_o.take(push))
        r_push = np.concatenate([a.take(own), b.take(own)]).take(push)
        f[:, 0] = np.bincount(r_push, weights=push_o[:, 0].take(k) * wp, minlength=n)
        f[:, 1] = np.bincount(r_push, weights=push_o[:, 1].take(k) * wp, minlength=n)
    rows = np.concatenate([a, b])
    cols = np.concatenate([b, a])
    w = np.concatenate([wa, wb])
    give: GiveWay | None = None
    if transit is not None:
        ts = true_rows(transit)
        if ts.size:
            assert v_pref is not None
            give, g_size = _give_way(cfg, n, ts, a, b, delta, r, vel, v_pref, a_yields,
                                     b_yields, classic, tight_m)
            # The give-way's size stands for its weight: it is the neighbour yielded to.
            w = w + g_size
    yielding[rows.take(true_rows(w > 0.0))] = True
    # Strongest applied neighbour per vehicle (for the head-on escape).
    best, _ = argmax_per_row(rows, cols, w, n)
    return f, yielding, best, pairs, give


def _give_way(
    cfg: PlannerConfig, n: int, ts: IntArray, a: IntArray, b: IntArray, delta: FloatArray,
    r: FloatArray, vel: FloatArray, v_pref: FloatArray, a_yields: BoolArray,
    b_yields: BoolArray, classic: ClassicPush, tight_m: FloatArray | None,
) -> tuple[GiveWay, FloatArray]:
    """The give-way of the pairs ``ts``; each side's change size (a's sides, then b's).

    ``tight_m`` is each pair's tight distance where it is not mutual_yield_distance_m.
    """
    m = a.shape[0]
    aa, bb = a.take(ts), b.take(ts)
    ya, yb = a_yields.take(ts), b_yields.take(ts)
    # One row per yielding side: a's sides first, then b's; every sum below keeps that order.
    ia, ib = true_rows(ya), true_rows(yb)
    on_a = np.arange(ia.size + ib.size) < ia.size
    pair = np.concatenate([ia, ib])
    tp = ts.take(pair)  # the side's pair among all pairs
    me = np.concatenate([aa.take(ia), bb.take(ib)])
    other = np.concatenate([bb.take(ia), aa.take(ib)])
    # The other's position relative to mine; my preferred velocity against the other's
    # present one (the other may not yield: Algorithm 1). delta points b -> a.
    rel_pos = np.concatenate([-take_rows(delta, tp[:ia.size]), take_rows(delta, tp[ia.size:])])
    v_other = take_rows(vel, other)
    rel_vel = take_rows(v_pref, me) - v_other
    # Clear of the mutual-yield distance too: a pass inside it would make both give way.
    rad: FloatArray | float
    if tight_m is None and not classic.grown:
        # One danger radius and one tight distance for all: one clearance radius (m).
        rad = max(cfg.danger_radius_m, cfg.mutual_yield_distance_m) + cfg.yield_margin_m
    else:
        tight_d = cfg.mutual_yield_distance_m if tight_m is None else tight_m.take(tp)
        rad = np.maximum(r.take(tp), tight_d) + cfg.yield_margin_m
    horizon = cfg.yield_horizon_s
    c = true_rows(inside_obstacle(rel_pos, rel_vel, rad, horizon))
    change = np.zeros((n, 2))
    giving = np.zeros(n, dtype=bool)
    size = np.zeros(2 * m)
    if c.size:
        pc = pair.take(c)
        # Both yield: each takes half, as in ORCA; one yields: it takes the whole change.
        share = np.where(ya.take(pc) & yb.take(pc), 0.5, 1.0)
        u = smallest_change(take_rows(rel_pos, c), take_rows(rel_vel, c),
                            rad if isinstance(rad, float) else rad.take(c), horizon,
                            take_rows(v_other, c))
        u[:, 0] *= share
        u[:, 1] *= share
        mc = me.take(c)
        # A UAV giving way to several at once takes one change that clears them all.
        change = combined_change(mc, u, n)
        giving[mc] = True
        size[np.where(on_a.take(c), tp.take(c), m + tp.take(c))] = row_norm(u)
    rows = np.concatenate([aa, bb])
    # The classic push of the same pairs is summed only where the change is refused.
    return GiveWay(change, giving, rows, ts, classic), size

