"""Giving way by the smallest change of velocity: a one-sided velocity obstacle per UAV pair.

Algorithm 1 picks who gives way; this module decides how (docs/tuning.md, "Giving way"). The
yielder's preferred velocity (its attraction, m/s, ENU) is tested against the truncated
velocity obstacle of the other UAV: the relative velocities that bring the pair within
R = r + yield_margin_m inside yield_horizon_s. Inside it, the yielder takes the smallest
change that puts the relative velocity on the obstacle's boundary (slowing down where that is
the nearest way out, a turn where that is); outside it, nothing, so a yielder returns to its
line as soon as the conflict is resolved. The construction is ORCA's (van den Berg et al.,
2011, as in RVO2's computeNewVelocity), but only the UAV that yields under Algorithm 1 takes
the change, in full; both take half only where both yield. A UAV giving way to several at
once takes one change meeting all their half-planes (combined_change), as ORCA's linear
program does, rather than the sum of the changes.
"""

from __future__ import annotations

import numpy as np

from companion.apf.arrays import EPS, BoolArray, FloatArray, IntArray, stack_xy, take_rows, true_rows

# The right leg passes "clearly ahead" of the other when its nearest point lies more than
# this fraction of the radius along the other's direction of flight (0.3: tuned on head-on
# and crossing seeds 0-5, circle seeds 0-5; docs/tuning.md shows the full run's other seeds).
BEHIND_FRACTION = 0.3
# Rounds of cyclic projection that combine one UAV's give-ways to several others (4: circle
# swaps seeds 0-59 all finished with 4 and 8, one did not with 2; docs/tuning.md).
GIVE_WAY_PASSES = 4


def inside_obstacle(rel_pos: FloatArray, rel_vel: FloatArray, radius: FloatArray | float,
                    horizon_s: float) -> BoolArray:
    """True where relative velocity ``rel_vel`` brings the pair within ``radius`` in the horizon.

    ``rel_pos`` is the other's position minus mine (m), ``rel_vel`` my velocity minus the
    other's (m/s): the gap at time t is rel_pos - rel_vel t, for t in [0, horizon_s].
    """
    px, py, vx, vy = rel_pos[:, 0], rel_pos[:, 1], rel_vel[:, 0], rel_vel[:, 1]
    vv = vx * vx + vy * vy
    t = np.minimum(np.maximum((px * vx + py * vy) / np.maximum(vv, EPS), 0.0), horizon_s)
    gx, gy = px - vx * t, py - vy * t
    out: BoolArray = gx * gx + gy * gy < radius * radius
    return out


def smallest_change(rel_pos: FloatArray, rel_vel: FloatArray, radius: FloatArray | float,
                    horizon_s: float, v_other: FloatArray) -> FloatArray:
    """The change u of ``rel_vel`` (m/s) that puts it on the truncated velocity obstacle's edge.

    ``v_other`` is the other's velocity (m/s): the change passes behind it where it can.

    For pairs already closer than ``radius`` the change is zero here: the tight pair's push
    and the safety filter separate them (companion.apf.pairs, companion.apf.safety). Head-on,
    both UAVs of a pair that yield turn right (rules of the air).
    """
    # Column by column: numpy broadcasts (k, 1) against (k, 2) several times slower.
    px, py, vx, vy = rel_pos[:, 0], rel_pos[:, 1], rel_vel[:, 0], rel_vel[:, 1]
    ox, oy = v_other[:, 0], v_other[:, 1]
    dist_sq = px * px + py * py
    r = radius
    wx, wy = vx - px / horizon_s, vy - py / horizon_s  # from the cut-off circle's centre
    w_sq = wx * wx + wy * wy
    dot1 = wx * px + wy * py
    # The cut-off circle (closest approach later than the horizon would be) or a leg.
    on_circle = (dot1 < 0.0) & (dot1 * dot1 > r * r * w_sq)
    w_len = np.sqrt(np.maximum(w_sq, EPS))
    k_circle = (r / horizon_s - w_len) / w_len
    leg = np.sqrt(np.maximum(dist_sq - r * r, 0.0))
    inv = 1.0 / np.maximum(dist_sq, EPS)
    rx, ry = -(px * leg + py * r) * inv, -(-px * r + py * leg) * inv
    # The right-hand leg by default: the yielder turns right, and head-on both turn right,
    # as the rules of the air have it. ORCA's nearest leg lets yielders in a crowd pick
    # either side and lock the middle of a circle swap (docs/tuning.md); one side for all
    # makes a roundabout of it.
    # Where the right leg passes clearly ahead of the other (its nearest point lies along
    # the other's velocity), the left leg passes behind it, and the yielder takes that.
    lx, ly = (px * leg - py * r) * inv, (px * r + py * leg) * inv
    qd = rx * px + ry * py
    qx, qy = qd * rx - px, qd * ry - py  # from the other to the leg
    speed_o = np.sqrt(ox * ox + oy * oy)
    ahead = qx * ox + qy * oy > BEHIND_FRACTION * speed_o * r
    dx, dy = np.where(ahead, lx, rx), np.where(ahead, ly, ry)
    ld = vx * dx + vy * dy
    outside = dist_sq > r * r
    ux = np.where(on_circle, k_circle * wx, ld * dx - vx)
    uy = np.where(on_circle, k_circle * wy, ld * dy - vy)
    return stack_xy(np.where(outside, ux, 0.0), np.where(outside, uy, 0.0))


def combined_change(rows: IntArray, u: FloatArray, n: int,
                    passes: int = GIVE_WAY_PASSES) -> FloatArray:
    """Per row 0..n-1, a change x meeting every side's half-plane x . u/|u| >= |u| (m/s).

    Each side's smallest change u puts the yielder on that pair's velocity obstacle's edge;
    the half-plane beyond it clears the pair (ORCA's construction). A row with one side takes
    u itself; with several, cyclic projection onto their half-planes (``passes`` rounds, in
    the sides' order) moves towards a change meeting all, instead of their sum, which
    overshoots where the sides agree and cancels where they oppose: summed, the changes of a
    circle swap's converging ring let it close up (docs/tuning.md, "One change for several").
    """
    out = np.zeros((n, 2))
    if not rows.size:
        return out
    one = np.bincount(rows, minlength=n).take(rows) == 1  # per side: its row has no other
    # One side: its own change, exactly.
    lone = true_rows(one)
    out[rows.take(lone)] = take_rows(u, lone)
    many = true_rows(~one & ((u[:, 0] != 0.0) | (u[:, 1] != 0.0)))
    if not many.size:
        return out
    # The rows with most sides first, each row's sides in their order: the rows with a k-th
    # side are then the first m_k, and each round works on slices, not gathers.
    rm = rows.take(many)
    count = np.bincount(rm, minlength=n)
    # One stable sort on (most sides first, then row): each row's sides keep their order.
    order = many.take(np.argsort(rm - count.take(rm) * n, kind="stable"))
    rs, us = rows.take(order), take_rows(u, order)
    start = np.ones(rs.size, dtype=bool)
    start[1:] = rs[1:] != rs[:-1]
    heads = true_rows(start)
    at = np.arange(rs.size)
    rank = at - np.maximum.accumulate(np.where(start, at, 0))
    size = np.sqrt(us[:, 0] * us[:, 0] + us[:, 1] * us[:, 1])
    nx, ny = us[:, 0] / size, us[:, 1] / size
    ox, oy = np.zeros(heads.size), np.zeros(heads.size)
    # The sides by rank, each rank's in row order: the rows with a k-th side are the first m_k.
    by_rank = np.argsort(rank, kind="stable")
    ends = np.cumsum(np.bincount(rank)).tolist()
    # Per rank: views of the first m_k rows' change and two scratch arrays, so that a round
    # is nine ufunc calls on them and nothing else (at N = 1000 the calls are the cost).
    sides = []
    lo = 0
    for hi in ends:
        sel = by_rank[lo:hi]
        sides.append((ox[:hi - lo], oy[:hi - lo], nx.take(sel), ny.take(sel), size.take(sel),
                      np.empty(hi - lo), np.empty(hi - lo)))
        lo = hi
    mul, add, sub, top = np.multiply, np.add, np.subtract, np.maximum
    for _ in range(passes):
        for vx, vy, sx, sy, sz, short, tmp in sides:
            # short = max(sz - (o . s), 0); o += short s: the same operations in the same order.
            mul(vx, sx, out=short)
            mul(vy, sy, out=tmp)
            add(short, tmp, out=short)
            sub(sz, short, out=short)
            top(short, 0.0, out=short)
            mul(short, sx, out=tmp)
            add(vx, tmp, out=vx)
            mul(short, sy, out=tmp)
            add(vy, tmp, out=vy)
    rows_many = rs.take(heads)
    out[rows_many, 0] = ox
    out[rows_many, 1] = oy
    return out
