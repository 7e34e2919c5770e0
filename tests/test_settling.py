"""Settling on a grid of goals (companion.apf.settling): the step aside, the settling pairs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.apf.neighbours import Candidates
from companion.apf.pairs import uav_forces
from companion.apf.push import ASIDE_PAST_STOP_M
from companion.apf.settling import aside_direction, near_goals_unsettled
from companion.config import PlannerConfig

A = np.array([0])
B = np.array([1])


def _aside(settled_at: tuple[float, float], v_passer: tuple[float, float],
           settled_is_a: bool = True) -> np.ndarray:
    """Direction row a is pushed, the settled UAV at ``settled_at`` and the passer at the origin."""
    pos = np.array([settled_at, (0.0, 0.0)]) if settled_is_a else np.array([(0.0, 0.0), settled_at])
    vel = np.array([(0.0, 0.0), v_passer]) if settled_is_a else np.array([v_passer, (0.0, 0.0)])
    delta = pos[0] - pos[1]
    unit = (delta / np.hypot(*delta))[None, :]
    out: np.ndarray = aside_direction(unit, vel, A, B, np.array([settled_is_a]),
                                      np.array([True]))[0]
    return out


def test_abeam_the_track_steps_off_it_with_half_the_line() -> None:
    # Settled 45 degrees off the passer's track (east at 10 m/s): across (0, 1) plus half
    # of the line (1, 1)/sqrt 2, normalised.
    got = _aside((20.0, 20.0), (10.0, 0.0))
    assert got == pytest.approx([0.252725, 0.967539], abs=1e-6)
    # Not along the track any more: the old push, (0.707, 0.707), herded it east.
    assert got[0] < 0.3


def test_dead_ahead_steps_to_the_passers_right() -> None:
    got = _aside((20.0, 0.0), (10.0, 0.0))
    assert got == pytest.approx([1 / math.sqrt(5), -2 / math.sqrt(5)], abs=1e-9)


def test_the_passer_as_row_a_pushes_the_settled_row_b_the_mirrored_way() -> None:
    # Row b steps aside: row a (the passer) is given the opposite of b's direction.
    got = _aside((20.0, 20.0), (10.0, 0.0), settled_is_a=False)
    assert got == pytest.approx([-0.252725, -0.967539], abs=1e-6)


def test_slow_passer_or_no_settled_one_keeps_the_line() -> None:
    assert _aside((20.0, 20.0), (0.5, 0.0)) == pytest.approx([math.sqrt(0.5)] * 2)
    unit = np.array([[0.6, 0.8]])
    vel = np.array([[0.0, 0.0], [10.0, 0.0]])
    got = aside_direction(unit, vel, A, B, np.array([True]), np.array([False]))
    assert got[0] == pytest.approx([0.6, 0.8])


def test_settling_pairs_are_near_a_goal_and_both_unsettled() -> None:
    d_goal = np.array([150.0, 90.0, 300.0, 20.0])
    a = np.array([0, 0, 1, 2])
    b = np.array([2, 1, 3, 3])
    near = d_goal <= 100.0
    assert near_goals_unsettled(near, a, b, None).tolist() == [False, True, True, True]
    settled = np.array([False, False, False, True])
    either = settled[a] | settled[b]
    assert near_goals_unsettled(near, a, b, either).tolist() == [False, True, False, False]


def _step_aside_push(cfg: PlannerConfig, gap_m: float) -> np.ndarray:
    """The push on a settled UAV (row 0, on its goal) of a passer ``gap_m`` away still coming."""
    p = np.array([[0.0, 0.0], [-gap_m, 0.0]])
    vel = np.array([[0.0, 0.0], [2.0, 0.0]])
    d_goal = np.array([0.0, 60.0])
    z0 = np.zeros(0, dtype=np.int64)
    cand = Candidates(np.array([1, 2]), p.copy(), 1e9, np.array([0]), np.array([1]), 0.0, z0, z0,
                      False)
    settled = np.array([True, False])
    f, *_ = uav_forces(cfg, cand, p, np.array([1, 2]), np.zeros(2), np.ones(2, dtype=bool),
                       np.zeros(2), vel, d_goal, np.zeros(2, dtype=bool), settled,
                       np.zeros(2), None, vel)
    out: np.ndarray = f[0]
    return out


def test_the_step_aside_reaches_past_the_safety_filters_stop() -> None:
    # The filter holds the passer r + safety_margin_m = 21 m off: a step aside ending at
    # aside_distance_m = 20 m would never push there, so it reaches 0.5 m past the stop.
    cfg = dataclasses.replace(PlannerConfig(), aside_distance_m=20.0, safety_margin_m=6.0)
    assert np.linalg.norm(_step_aside_push(cfg, 21.2)) > 0.0
    assert np.all(_step_aside_push(cfg, 21.6) == 0.0)
    # With the stop inside aside_distance_m the key alone decides.
    near_stop = dataclasses.replace(cfg, safety_margin_m=3.0)
    assert np.all(_step_aside_push(near_stop, 21.2) == 0.0)
    assert np.linalg.norm(_step_aside_push(near_stop, 19.8)) > 0.0
    # The defaults: 21.5 m, the filter's stop (21 m) plus 0.5 m.
    assert PlannerConfig().aside_distance_m == pytest.approx(
        PlannerConfig().danger_radius_m + PlannerConfig().safety_margin_m + ASIDE_PAST_STOP_M)
