"""Timed conflicts with manned traffic, and the cheapest way out of an aircraft's corridor.

The predicted protection volume of an aircraft (companion.apf.obstacles.traffic_forces) is
where it may be over the look-ahead: a capsule 2 protect_h wide along its track. A UAV is in
conflict with it only when, flying its leg, it would come near the aircraft itself (a timed
closest approach). Such a UAV whose leg enters the corridor flies to the point on the
corridor's edge that makes start -> edge -> goal shortest (a reflection, as a light ray) and
holds there until the aircraft is past; one that cannot get there in time is left to the
repulsion. All lengths in m, speeds in m/s, times in s, ENU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.apf.arrays import BoolArray, FloatArray, IntArray, row_dot, row_norm, take_rows, true_rows
from companion.apf.obstacles import LevelPairs, TrafficPairs, level_pairs
from companion.config import PlannerConfig, TrafficConfig
from companion.traffic import TrafficTracks, vertical_gap

TRAFFIC_STILL_MPS = 0.5  # an aircraft slower than this is a disk to fly round, not a track
EXIT_FEASIBLE_FRACTION = 0.5  # an exit counts if reached with this share of its margin to spare
EXIT_REACHED_M = 10.0  # a UAV this close to its exit is on the corridor's edge
EXIT_NEAR_WEIGHT = 0.01  # of the distance to an exit, added to its path length (tie-break)
EXIT_TAKE_SLACK_S = 10.0  # ... and a new one only if it could start this much later: no
# exit is taken that a few seconds of other pushes would make late (it is kept on a plain check)

# A UAV's course for the timed conflict test: its leg (N, 2; m), present speed (N,; m/s)
# and cruise speed (m/s).
Course = tuple[FloatArray, FloatArray, float]


def drop_rows(pairs: TrafficPairs | None, rows: BoolArray) -> TrafficPairs | None:
    """The safety filter's traffic constraints without those of the given rows."""
    if pairs is None:
        return None
    i, clear, unit, approach = pairs
    keep = true_rows(~rows[i])
    return i[keep], clear[keep], take_rows(unit, keep), approach[keep]


def _closest_on(r: FloatArray, w: FloatArray, t0: FloatArray, t1: FloatArray) -> FloatArray:
    """min over t in [t0, t1] of |r + w t| per row (m; r in m, w in m/s, t in s)."""
    ww = row_dot(w, w)
    t = np.where(ww > 1e-12, -row_dot(r, w) / np.maximum(ww, 1e-12), t0)
    t = np.minimum(np.maximum(t, t0), t1)
    out: FloatArray = row_norm(r + w * t[:, None])
    return out


def _miss_from(
    p: FloatArray, to_t: FloatArray, speed: FloatArray, a: FloatArray, v: FloatArray,
    horizon_s: float, start_s: FloatArray,
) -> FloatArray:
    """timed_miss for a UAV that holds at p until start_s and then flies its leg."""
    leg = row_norm(to_t)
    moving = (speed > TRAFFIC_STILL_MPS) & (leg > 1e-9)
    u = np.where(moving[:, None], to_t / np.maximum(leg, 1e-9)[:, None], 0.0)
    t0 = np.minimum(start_s, horizon_s)
    t_end = np.where(moving, np.minimum(t0 + leg / np.maximum(speed, 1e-9), horizon_s), t0)
    r0 = p - a
    before = _closest_on(r0, -v, np.zeros_like(t0), t0)
    w = u * speed[:, None] - v
    # On the leg at time t the UAV is at p + u speed (t - t0): r0 - u speed t0 + w t.
    on_leg = _closest_on(r0 - u * (speed * t0)[:, None], w, t0, t_end)
    end = p + np.where(moving[:, None], to_t, 0.0) - a
    held = _closest_on(end, -v, t_end, np.full_like(t_end, horizon_s))
    out: FloatArray = np.minimum(np.minimum(before, on_leg), held)
    return out


def timed_miss(
    p: FloatArray, to_t: FloatArray, speed: FloatArray, a: FloatArray, v: FloatArray,
    horizon_s: float, delay_s: FloatArray | float = 0.0,
) -> FloatArray:
    """Closest horizontal approach (m) of a UAV flying its leg and an aircraft, per row.

    The UAV flies from p along to_t at ``speed`` and then holds at its end; the aircraft
    flies from a at v; both over [0, horizon_s]. A still UAV holds at p. With a delay (its
    speed-up, say) the UAV may start at once or up to delay_s late: the smallest miss of a
    start at 0, half and all of it (a late start is worse ahead of an aircraft, an early one
    behind it).
    """
    d = np.broadcast_to(np.asarray(delay_s, dtype=np.float64), speed.shape)
    out = _miss_from(p, to_t, speed, a, v, horizon_s, np.zeros(speed.shape))
    if np.any(d > 0.0):
        for share in (0.5, 1.0):
            out = np.minimum(out, _miss_from(p, to_t, speed, a, v, horizon_s, share * d))
    return out


def in_conflict(
    tc: TrafficConfig, tr: TrafficTracks, p: FloatArray, course: Course, i: IntArray, k: IntArray,
) -> BoolArray:
    """Which (UAV i, aircraft k) pairs come within the volume plus the band, timed.

    The closest approach is taken at the cruise speed and at the present speed (a slower
    UAV crosses later; a still one holds): either within protect_h plus the band is a conflict.
    """
    to_t, speed_now, cruise = course
    a = take_rows(tr.pos[:, :2], k)
    v = take_rows(tr.vel[:, :2], k)
    pi, leg = take_rows(p, i), take_rows(to_t, i)
    reach = tr.protect_h_m + tc.warning_band_m
    fast = timed_miss(pi, leg, np.full(i.size, cruise), a, v, tr.horizon_s)
    slow = timed_miss(pi, leg, take_rows(speed_now, i), a, v, tr.horizon_s)
    out: BoolArray = (fast < reach) | (slow < reach)
    return out


@dataclass(frozen=True)
class Conflicts:
    """The (UAV, moving aircraft) pairs at one level within the band, timed when a course is
    given: rows, aircraft, clearance to the predicted volume (m). Empty: none."""

    i: IntArray
    k: IntArray
    c: FloatArray


def conflicts(
    tc: TrafficConfig, tr: TrafficTracks, p: FloatArray, z: FloatArray, course: Course | None,
    lp: LevelPairs | None = None,
) -> Conflicts:
    """This tick's conflicts, from its level_pairs (``lp``; built here if not given)."""
    if lp is None:
        lp = level_pairs(tc, tr, p, z)
    if lp is None:
        z_i = np.zeros(0, dtype=np.int64)
        return Conflicts(z_i, z_i, np.zeros(0))
    # A still aircraft is a disk to fly round (the repulsion does that): no track to time.
    moving = row_norm(np.nan_to_num(tr.vel[:, :2])) > TRAFFIC_STILL_MPS
    near = true_rows(moving[lp.k])
    if course is not None and near.size:
        near = near[in_conflict(tc, tr, p, course, lp.i[near], lp.k[near])]
    return Conflicts(lp.i[near], lp.k[near], lp.c[near])


def traffic_waits(
    cfg: PlannerConfig, tc: TrafficConfig, tr: TrafficTracks, p: FloatArray, to_t: FloatArray,
    z: FloatArray, course: Course | None = None, got: Conflicts | None = None,
) -> tuple[BoolArray, FloatArray]:
    """Rows that wait outside a predicted volume their leg enters, and each row's clearance.

    A UAV whose leg to its aim point (``to_t``) enters the corridor of an aircraft it is near
    (in the warning band, outside the volume) has two ways over: round the volume, or a wait
    until the aircraft is past. The volume of an aircraft faster than the UAV grows ahead of
    it faster than the UAV can fly round it, so the detour is along its side until it has
    passed: a wait at the edge costs the same time and no path. Round a slower one (a
    hovering helicopter: a disk) the detour is half its circumference; the wait, until it is
    protect_h past the leg, is taken when that is sooner. Returns the waiting rows and the
    smallest clearance (m) of each row to the volumes it waits for (inf elsewhere). ``got``:
    this tick's conflicts for ``course``, if already found.
    """
    n = p.shape[0]
    wait = np.zeros(n, dtype=bool)
    clear = np.full(n, np.inf)
    if got is None:
        got = conflicts(tc, tr, p, z, course)
    if not got.i.size:
        return wait, clear
    i, k, c = got.i, got.k, got.c
    # Only a UAV outside every volume whose every near aircraft is waited for waits: the
    # wait leaves the aircraft's push out.
    near_count = np.bincount(i, minlength=n)
    out = true_rows(c > 0.0)
    i, k, c = i[out], k[out], c[out]
    v = take_rows(tr.vel[:, :2], k)
    speed = row_norm(v)
    along = v / speed[:, None]
    normal = np.stack([-along[:, 1], along[:, 0]], axis=-1)
    rel0 = take_rows(p, i) - take_rows(tr.pos[:, :2], k)
    rel1 = rel0 + take_rows(to_t, i)
    h0, h1 = row_dot(rel0, normal), row_dot(rel1, normal)
    across = h0 * h1 < 0.0  # the leg crosses the track's line
    frac = np.where(across, h0 / np.where(across, h0 - h1, 1.0),
                    np.where(np.abs(h1) < np.abs(h0), 1.0, 0.0))
    # The leg's point nearest the track's line: where it crosses, else its nearer end (a
    # goal inside the volume is flown to once the aircraft is past, not fled from later).
    near_pt = rel0 + (rel1 - rel0) * frac[:, None]
    x = row_dot(near_pt, along)  # m along the track
    enters = np.abs(row_dot(near_pt, normal)) < tr.protect_h_m
    enters &= (x > -tr.protect_h_m) & (x < speed * tr.horizon_s + tr.protect_h_m)
    t_wait = (x + tr.protect_h_m) / speed
    t_detour = np.where(speed < cfg.max_speed_mps,
                        np.pi * tr.protect_h_m / cfg.max_speed_mps, np.inf)
    w = true_rows(enters & (t_wait <= t_detour))
    wait_count = np.bincount(i[w], minlength=n)
    w = w[wait_count[i[w]] == near_count[i[w]]]
    wait[i[w]] = True
    np.minimum.at(clear, i[w], c[w])
    return wait, clear


def _turn_s(cfg: PlannerConfig, vel: FloatArray, to_e: FloatArray) -> FloatArray:
    """Time (s) to change from vel (m/s) to cruise along to_e: the acceleration limit and
    the vehicle's velocity-loop lag (a speed-up from a hover is a ramp: half of it is lost)."""
    d = row_norm(to_e)
    want = to_e * (cfg.max_speed_mps / np.maximum(d, 1e-9))[:, None]
    out: FloatArray = row_norm(want - vel) / cfg.max_accel_mps2 + cfg.safety_lag_s
    return out


def traffic_exits(
    cfg: PlannerConfig, tc: TrafficConfig, tr: TrafficTracks, p: FloatArray, to_t: FloatArray,
    z: FloatArray, course: Course, vel: FloatArray, exiting: BoolArray,
    got: Conflicts | None = None,
) -> tuple[BoolArray, FloatArray]:
    """Rows to fly to a point on a corridor's edge and hold there, and that point (N, 2; m).

    For each UAV in a timed conflict whose leg enters the corridor (|offset| < protect_h from
    the track line): of the two edges, offset +-(protect_h + traffic_exit_margin_m), the point
    e minimising |p - e| + |e - goal| (the goal reflected in the edge when both are inside;
    where the leg meets the edge otherwise), among those the UAV reaches at cruise speed while
    the aircraft stays more than protect_h plus half the margin away. A UAV with exits from
    two aircraft, or none in time, has none (the repulsion and the configured action act).
    ``got``: this tick's conflicts for ``course``, if already found.
    """
    n = p.shape[0]
    has = np.zeros(n, dtype=bool)
    exit_pt = p.copy()
    if got is None:
        got = conflicts(tc, tr, p, z, course)
    if not got.i.size:
        return has, exit_pt
    i, k = got.i, got.k
    a = take_rows(tr.pos[:, :2], k)
    v = take_rows(tr.vel[:, :2], k)
    along = v / row_norm(v)[:, None]
    normal = np.stack([-along[:, 1], along[:, 0]], axis=-1)
    rel0 = take_rows(p, i) - a
    rel1 = rel0 + take_rows(to_t, i)
    hs, hg = row_dot(rel0, normal), row_dot(rel1, normal)
    r = tr.protect_h_m
    lo, hi = np.minimum(hs, hg), np.maximum(hs, hg)
    enters = (lo < r) & (hi > -r)  # the leg's offsets overlap (-r, r)
    edge = r + cfg.traffic_exit_margin_m
    # ... and flying it now would come within the exit's distance of the aircraft itself: a
    # UAV on an exit resumes its leg as soon as that keeps it as far away as the exit does.
    leg = take_rows(to_t, i)
    leg_miss = timed_miss(rel0, leg, np.full(i.size, cfg.max_speed_mps), np.zeros_like(rel0), v,
                          tr.horizon_s, delay_s=_turn_s(cfg, take_rows(vel, i), leg))
    enters &= leg_miss < edge
    best = np.full(i.size, np.inf)
    best_e = rel0.copy()
    for side in (1.0, -1.0):
        s_out, g_out = side * hs >= edge, side * hg >= edge
        # Both inside this edge: reflect the goal in it; on either side: the leg meets it.
        h_goal = np.where(~s_out & ~g_out, 2.0 * side * edge - hg, hg)
        goal_ref = rel1 + (h_goal - hg)[:, None] * normal
        dh = h_goal - hs
        lam = np.where(np.abs(dh) > 1e-9, (side * edge - hs) / np.where(np.abs(dh) > 1e-9, dh, 1.0),
                       0.0)
        lam = np.minimum(np.maximum(lam, 0.0), 1.0)
        e = rel0 + (goal_ref - rel0) * lam[:, None]
        # On the edge already, waiting, with the goal in the corridor abeam a point nearer the
        # aircraft:
        # slide there (the edge is clear of the aircraft at every time), so the aircraft is
        # past sooner and the way in is the shortest.
        abeam = rel1 + (side * edge - hg)[:, None] * normal
        on_edge = row_norm(e - rel0) < EXIT_REACHED_M
        upstream = row_dot(abeam - e, along) < 0.0  # towards the aircraft: it passes sooner
        inside_goal = np.abs(hg) < edge  # not a leg across the corridor
        e = np.where((on_edge & inside_goal & upstream)[:, None], abeam, e)
        to_e = e - rel0
        # Equal paths (a leg across the corridor, via either edge): the nearer edge, so the
        # wait is on this side of the track rather than across it ahead of the aircraft.
        cost = np.where(s_out & g_out, np.inf,
                        row_norm(goal_ref - rel0) + EXIT_NEAR_WEIGHT * row_norm(to_e))
        delay = _turn_s(cfg, take_rows(vel, i), to_e) + np.where(exiting[i], 0.0, EXIT_TAKE_SLACK_S)
        miss = timed_miss(rel0, to_e, np.full(i.size, cfg.max_speed_mps), np.zeros_like(rel0), v,
                          tr.horizon_s, delay_s=delay)
        ok = miss > r + EXIT_FEASIBLE_FRACTION * cfg.traffic_exit_margin_m
        better = enters & ok & (cost < best)
        best = np.where(better, cost, best)
        best_e = np.where(better[:, None], e, best_e)
    got_exit = true_rows(np.isfinite(best))
    if not got_exit.size:
        return has, exit_pt
    e_abs = take_rows(best_e, got_exit) + take_rows(a, got_exit)
    # An exit from one corridor must not lead into another: checked against every aircraft,
    # and of a UAV's exits that pass, the shortest is flown.
    rows = i[got_exit]
    slack = np.where(exiting[rows], 0.0, EXIT_TAKE_SLACK_S)
    clear = true_rows(_clear_of_all(cfg, tr, p, z, take_rows(vel, rows), rows, e_abs, slack))
    got_exit, e_abs = got_exit[clear], take_rows(e_abs, clear)
    order = np.lexsort((best[got_exit], i[got_exit]))
    rows = i[got_exit[order]]
    first = np.ones(rows.size, dtype=bool)
    first[1:] = rows[1:] != rows[:-1]
    has[rows[first]] = True
    exit_pt[rows[first]] = take_rows(e_abs, order[first])
    return has, exit_pt


def _clear_of_all(
    cfg: PlannerConfig, tr: TrafficTracks, p: FloatArray, z: FloatArray, vel: FloatArray,
    rows: IntArray, e: FloatArray, slack_s: FloatArray,
) -> BoolArray:
    """Whether the flight of each row to its exit e (and the hold there) keeps clear of
    every aircraft at its level by protect_h plus half the margin, starting slack_s late."""
    ok = np.ones(rows.size, dtype=bool)
    need = tr.protect_h_m + EXIT_FEASIBLE_FRACTION * cfg.traffic_exit_margin_m
    cruise = np.full(rows.size, cfg.max_speed_mps)
    pr = take_rows(p, rows)
    delay = _turn_s(cfg, vel, e - pr) + slack_s
    for k in range(tr.pos.shape[0]):
        if not (np.isfinite(tr.pos[k, :2]).all() and np.isfinite(tr.vel[k]).all()):
            continue
        gap = vertical_gap(z[rows], np.full(rows.size, tr.pos[k, 2]),
                           np.full(rows.size, tr.vel[k, 2] * tr.horizon_s))
        level = np.where(np.isnan(gap), True, gap < tr.protect_v_m)
        miss = timed_miss(pr, e - pr, cruise, np.broadcast_to(tr.pos[k, :2], pr.shape),
                          np.broadcast_to(tr.vel[k, :2], pr.shape), tr.horizon_s, delay)
        ok &= ~level | (miss > need)
    return ok


def timed_clear(
    cfg: PlannerConfig, tc: TrafficConfig, tr: TrafficTracks, p: FloatArray, z: FloatArray,
    to_t: FloatArray, vel: FloatArray, lp: LevelPairs | None = None,
) -> BoolArray:
    """Rows whose leg, flown now at cruise speed, keeps protect_h plus the exit margin from
    every aircraft near them (timed): the predicted volume need not push them. ``lp``: this
    tick's level_pairs, if already built."""
    n = p.shape[0]
    free = np.ones(n, dtype=bool)
    if lp is None:
        lp = level_pairs(tc, tr, p, z)
    if lp is None:
        return free
    i = lp.i
    a = take_rows(tr.pos[:, :2], lp.k)
    v = take_rows(tr.vel[:, :2], lp.k)
    leg = take_rows(to_t, i)
    pi = take_rows(p, i)
    miss = timed_miss(pi, leg, np.full(i.size, cfg.max_speed_mps), a, v, tr.horizon_s,
                      delay_s=_turn_s(cfg, take_rows(vel, i), leg))
    # A still aircraft is a disk to fly round (the push does that), never clear this way.
    bad = (miss < tr.protect_h_m + cfg.traffic_exit_margin_m) | (row_norm(v) <= TRAFFIC_STILL_MPS)
    free[i[bad]] = False
    return free
