"""Settling on a grid of goals: the tight distance there, and the settled UAV's step aside.

Near the goals (either UAV of a pair within 2 r_g of its goal, neither settled) two UAVs are
slowing down onto goals that may be only 40 m apart: the transit tight distance (30 m, where
both UAVs yield in full along the line between them) would keep every UAV of such a grid
inside its neighbours' tight rings, and two UAVs swapping goals along a row bounce off each
other head-on. There the pair is tight only within r + ``goal_tight_margin_m`` (20 m by
default), and outside it the yielder gives way by the smallest velocity change, as in
transit (companion.apf.giveway), which keeps them that margin further apart again.

A settled UAV that a UAV still coming to its goal passes within the tight distance steps
aside (settle_right_of_way). Pushed along the line between them it is herded ahead of the
passer along its track, and pinned between it and the next goal; it steps off the passer's
track instead: across the passer's velocity, on the side it is already on, with a part of
the line kept so the pair still opens (docs/tuning.md, "Settling on a grid of goals").
"""

from __future__ import annotations

import numpy as np

from companion.apf.arrays import EPS, BoolArray, FloatArray, IntArray, stack_xy, take_rows, where_rows

# The part of the line between the pair kept in the step aside: the pair opens while the
# settled UAV moves off the track (0.5: every crowded seed 0-39 finished, against one locked
# with 0; the perturbed and held-out figures of the default are in docs/tuning.md).
ASIDE_LINE_WEIGHT = 0.5
# A passer slower than this has no track to step off: the push stays along the line.
ASIDE_MIN_SPEED_MPS = 1.0
# Nearer the passer's track than this fraction of the gap, a settled UAV is dead ahead of it.
ASIDE_ON_TRACK = 0.2


def near_goals_unsettled(near_goal: BoolArray, a: IntArray, b: IntArray,
                         pair_settled: BoolArray | None) -> BoolArray:
    """Pairs (rows a, b) either UAV of which is near its goal (``near_goal`` per row), neither settled.

    ``pair_settled`` is where either side is settled (None: neither anywhere).
    """
    out: BoolArray = near_goal.take(a) | near_goal.take(b)
    if pair_settled is not None:
        out &= ~pair_settled
    return out


def aside_direction(unit: FloatArray, vel: FloatArray, a: IntArray, b: IntArray,
                    a_steps: BoolArray, steps: BoolArray) -> FloatArray:
    """Per pair, the direction row a is pushed (b the opposite way): off the passer's track.

    ``a_steps`` says which of the pair steps aside (the other passes), ``steps`` which pairs
    have one stepping aside; elsewhere, and where the passer is slower than
    ASIDE_MIN_SPEED_MPS, the direction is ``unit`` (b -> a), unchanged.
    """
    v_pass = where_rows(a_steps, take_rows(vel, b), take_rows(vel, a))
    vx, vy = v_pass[:, 0], v_pass[:, 1]
    speed = np.sqrt(vx * vx + vy * vy)
    hx, hy = vx / np.maximum(speed, EPS), vy / np.maximum(speed, EPS)
    # From the passer to the one stepping aside.
    sign = np.where(a_steps, 1.0, -1.0)
    ox, oy = sign * unit[:, 0], sign * unit[:, 1]
    along = ox * hx + oy * hy
    px, py = ox - along * hx, oy - along * hy
    off = np.sqrt(px * px + py * py)
    # Dead ahead on the track: step to the passer's right (rules of the air).
    on_track = off < ASIDE_ON_TRACK
    px = np.where(on_track, hy, px / np.maximum(off, EPS))
    py = np.where(on_track, -hx, py / np.maximum(off, EPS))
    dx, dy = px + ASIDE_LINE_WEIGHT * ox, py + ASIDE_LINE_WEIGHT * oy
    norm = np.maximum(np.sqrt(dx * dx + dy * dy), EPS)
    use = steps & (speed > ASIDE_MIN_SPEED_MPS)
    return where_rows(use, stack_xy(sign * dx / norm, sign * dy / norm), unit)
