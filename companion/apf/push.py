"""The classic push of UAV pairs (equation [6] with the settling and predictive rules), by pair.

A pair in transit gives way by a change of velocity (companion.apf.giveway), and its push is
flown only where that change is refused, which is rare; so the push is computed for the
pairs asked for (the rest at the tick's start, the refused ones' on demand) instead of for
all pairs each tick. Every term is elementwise per pair: a pair's push is the same whichever
pairs are asked for with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.apf.arrays import (
    EPS,
    BoolArray,
    FloatArray,
    IntArray,
    any_true,
    stack_xy,
    take_rows,
    true_rows,
)
from companion.apf.potentials import uav_repulsion_magnitude
from companion.apf.settling import aside_direction
from companion.config import PlannerConfig

PREDICT_MIN_REL_SPEED_MPS = 0.5  # below this relative speed the pair is treated as static
ASIDE_PAST_STOP_M = 0.5  # the step aside reaches at least this far beyond the filter's stop (m)


@dataclass(frozen=True)
class ClassicPush:
    """Per pair (rows a, b), the inputs of the classic push; ``at`` gives it for chosen pairs."""

    cfg: PlannerConfig
    a: IntArray
    b: IntArray
    unit: FloatArray  # b -> a
    d: FloatArray  # centre distance (m)
    r: FloatArray  # danger radius (m)
    grown: bool  # some vehicle's radius is grown: r differs between pairs
    tight: BoolArray
    a_yields: BoolArray
    b_yields: BoolArray
    a_first: BoolArray  # Algorithm 1's choice: a passes, b gives way
    vel: FloatArray  # per row (N, 2), m/s
    dv: FloatArray  # vel a - vel b (m/s)
    vv: FloatArray  # |dv|^2
    t_cpa: FloatArray  # time to the closest approach (s)
    miss: FloatArray  # the predicted gap at it, b -> a (m)
    d_goal: FloatArray | None  # per row, distance to the own goal (m)
    settle_r: float  # within this of its goal a UAV is settling (m)
    holding: BoolArray | None  # per row, holding on its goal (None: none is)
    settled: BoolArray | None  # per row, settled on its goal
    both: BoolArray | None  # per pair, right of way among settled UAVs decides

    def at(self, idx: IntArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """For the pairs ``idx``: the push's direction on row a (b the opposite), its size on a, on b."""
        cfg = self.cfg
        a, b = self.a.take(idx), self.b.take(idx)
        d, r, tight = self.d.take(idx), self.r.take(idx), self.tight.take(idx)
        unit = take_rows(self.unit, idx)
        # One danger radius for all pairs unless some vehicle is grown: scalar terms are cheaper.
        mag = uav_repulsion_magnitude(cfg, d, r if self.grown else cfg.danger_radius_m)
        held = None if self.holding is None else self.holding.take(a) | self.holding.take(b)
        if held is not None and any_true(held):
            # A UAV holding on its goal is a static obstacle: its warning ring is the obstacle
            # band t, not the band s sized for UAVs closing at speed.
            t_band = np.full(d.shape, cfg.obstacle_warning_band_m)
            mag = np.where(held, uav_repulsion_magnitude(cfg, d, r, t_band), mag)
        if cfg.settling_band_m > 0.0 and self.d_goal is not None:
            # Opt-in: a pair settling on goals (either within the settling radius of its goal,
            # where the give-way leaves them to these rules) repels within settling_band_m, not
            # s: s is sized for UAVs closing at cruise, and a grid of goals 40-55 m apart keeps
            # every arriving UAV inside the rings of all its neighbours (docs/tuning.md, "A
            # settling band"). Tight pairs keep their full push, and a pair with a holding UAV
            # its band t (above).
            near_goals = ~tight & ((self.d_goal.take(a) <= self.settle_r)
                                   | (self.d_goal.take(b) <= self.settle_r))
            if held is not None:
                near_goals &= ~held
            if any_true(near_goals):
                narrow = uav_repulsion_magnitude(cfg, d, r, np.full(d.shape, cfg.settling_band_m))
                mag = np.where(near_goals, narrow, mag)
        both = None if self.both is None else self.both.take(idx)
        mag_a = mag_b = mag
        if cfg.goal_fade and self.d_goal is not None:
            # Near its own goal a UAV's repulsion fades (x (d_g / r_g)^2), so it can settle on a
            # goal beside a holding UAV; never when the pair is tight.
            fade = np.minimum(1.0, self.d_goal / cfg.goal_radius_m) ** 2
            if self.holding is not None:
                # A UAV holding on its goal does not move: inside its own goal radius a UAV
                # only keeps the tight distance from it (the safety filter does the rest).
                near = self.d_goal <= cfg.goal_radius_m
                fade_ab = np.where(self.holding.take(b) & near.take(a), 0.0, fade.take(a))
                fade_ba = np.where(self.holding.take(a) & near.take(b), 0.0, fade.take(b))
            else:
                fade_ab, fade_ba = fade.take(a), fade.take(b)
            mag_a = np.where(tight, mag, mag * fade_ab)
            mag_b = np.where(tight, mag, mag * fade_ba)
            if both is not None:
                # Right of way decides: the UAV stepping aside is pushed in full within
                # R = aside_distance_m, however near its goal it is. R reaches past the safety
                # filter's stop (r + safety_margin_m), which holds a passer there: a band
                # ending at the stop would never push, and a grid of goals locked (20 m with
                # the stop at 20 m left 10 of the 40 crowded grids unfinished).
                reach = np.maximum(cfg.aside_distance_m, r + cfg.safety_margin_m + ASIDE_PAST_STOP_M)
                band = reach - r
                aside = uav_repulsion_magnitude(cfg, d, r, band)
                mag_a = np.where(both, aside, mag_a)
                mag_b = np.where(both, aside, mag_b)
        push_a = unit
        if cfg.goal_give_way and both is not None:
            # A settled UAV steps off the track of the UAV it gives way to, not ahead along it.
            assert self.settled is not None
            sa, sb = self.settled.take(a), self.settled.take(b)
            push_a = aside_direction(unit, self.vel, a, b, sa, both & (sa ^ sb))
        if cfg.predictive_repulsion:
            # Algorithm 1's choice passes behind the other; when both yield, the other is
            # pushed the opposite way (ahead), so the two never both brake into an orbit.
            # Once tight, the quickest separation is straight apart; a pair that is not
            # closing keeps the push along the line between them.
            vv = self.vv.take(idx)
            sel = true_rows(~tight & (self.t_cpa.take(idx) > 0.0)
                            & (vv > PREDICT_MIN_REL_SPEED_MPS**2))
            if sel.size:
                first = self.a_first.take(idx).take(sel)
                passer = np.where(first, 1.0, -1.0)
                v_other = take_rows(self.vel, np.where(first, b.take(sel), a.take(sel)))
                rows = idx.take(sel)
                behind = predictive_direction(cfg, take_rows(self.dv, rows), vv.take(sel),
                                              take_rows(self.miss, rows), passer, v_other)
                push_a = push_a.copy()
                push_a[sel, 0] = passer * behind[:, 0]
                push_a[sel, 1] = passer * behind[:, 1]
        return push_a, mag_a * self.a_yields.take(idx), mag_b * self.b_yields.take(idx)


def predictive_direction(
    cfg: PlannerConfig,
    dv: FloatArray,
    vv: FloatArray,
    miss: FloatArray,
    passer: FloatArray,
    v_other: FloatArray,
) -> FloatArray:
    """Push direction for the passer of each closing pair: the predicted miss at closest approach.

    A yielder pushed along the line between the pair now is herded along by a crossing
    neighbour; pushed along the predicted miss vector it opens the miss instead, and on
    an exact collision course it passes behind the other (or to the right, head-on).
    ``passer`` is +1 where row a passes (b -> a frame) and -1 where row b does.
    """
    # Column by column: numpy broadcasts (k, 1) against (k, 2) several times slower.
    q = np.sqrt(np.maximum(vv, EPS))
    rel_x = passer * dv[:, 0] / q
    rel_y = passer * dv[:, 1] / q
    # right of the passer's relative motion: (rel_y, -rel_x)
    # Of the two perpendiculars take the one against the other's velocity (behind it).
    behind = -(rel_y * v_other[:, 0] + -rel_x * v_other[:, 1])
    side = np.where(np.abs(behind) > 1e-6, np.sign(behind), 1.0)
    blend_x = passer * miss[:, 0] + side * rel_y * cfg.danger_radius_m
    blend_y = passer * miss[:, 1] + side * -rel_x * cfg.danger_radius_m
    norm = np.maximum(np.sqrt(blend_x * blend_x + blend_y * blend_y), EPS)
    return stack_xy(blend_x / norm, blend_y / norm)
