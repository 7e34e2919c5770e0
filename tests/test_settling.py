"""Settling on a grid of goals (companion.apf.settling): the step aside, the settling pairs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.apf.settling import aside_direction, near_goals_unsettled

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
    assert near_goals_unsettled(d_goal[a], d_goal[b], 100.0, None).tolist() == [False, True,
                                                                             True, True]
    settled = np.array([False, False, False, True])
    either = settled[a] | settled[b]
    assert near_goals_unsettled(d_goal[a], d_goal[b], 100.0, either).tolist() == [False, True,
                                                                               False, False]
