"""Giving way in transit: the smallest change of velocity (companion.apf.giveway) and its use."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from companion import planner as planner_module
from companion.apf import pairs as pairs_module
from companion.apf.giveway import combined_change, inside_obstacle, smallest_change
from companion.apf.neighbours import Candidates
from companion.config import PlannerConfig, load_config
from companion.planner import GIVE_WAY_VETO_PUSH_MPS, FleetInput, Obstacles, Planner
from companion.simulate import run_simulation
from tests.test_fault_matrix_e2e import CROSSING

CFG = PlannerConfig()
CLASSIC = dataclasses.replace(CFG, velocity_yield=False)


def row(*v: float) -> np.ndarray:
    return np.array([v], dtype=np.float64)


def test_head_on_change_grazes_the_radius_and_both_take_the_same_side() -> None:
    # Other 100 m east closing at 20 m/s; radius 35 m over 10 s.
    rel_pos, rel_vel, r = row(100.0, 0.0), row(20.0, 0.0), np.array([35.0])
    assert inside_obstacle(rel_pos, rel_vel, r, 10.0).tolist() == [True]
    u = smallest_change(rel_pos, rel_vel, r, 10.0, row(-10.0, 0.0))
    # The right leg's nearest point would lie r^2/d = 12.25 m ahead of the other along its
    # track, over 0.3 r: the left leg at asin(35/100) is taken (north, when eastbound).
    leg = np.sqrt(100.0**2 - 35.0**2)
    d = np.array([leg, 35.0]) / 100.0
    np.testing.assert_allclose(u[0], 20.0 * d[0] * d - np.array([20.0, 0.0]), atol=1e-12)
    assert u[0].tolist() == pytest.approx([-2.45, 6.557248], abs=1e-6)
    after = rel_vel + u
    t = (rel_pos @ after[0]) / (after[0] @ after[0])
    miss = np.linalg.norm(rel_pos[0] - after[0] * t)
    assert miss == pytest.approx(35.0, abs=1e-9)
    # The other UAV, looking back, takes the mirror side (south, when westbound): they pass.
    u2 = smallest_change(-rel_pos, -rel_vel, r, 10.0, row(10.0, 0.0))
    np.testing.assert_allclose(u2, -u, atol=1e-12)


def test_a_pair_already_inside_the_radius_gets_no_change() -> None:
    u = smallest_change(row(20.0, 0.0), row(5.0, 0.0), np.array([35.0]), 10.0, row(0.0, 0.0))
    assert u.tolist() == [[0.0, 0.0]]


def test_the_change_passes_behind_a_uav_crossing_ahead() -> None:
    # The other crosses 60 m ahead from west to east (a right turn would run along with it).
    rel_pos = row(0.0, 60.0)
    v_other = row(10.0, 0.0)
    rel_vel = row(0.0, 10.0) - v_other
    u = smallest_change(rel_pos, rel_vel, np.array([20.0]), 10.0, v_other)
    after = rel_vel[0] + u[0]
    # My closest point to it lies behind it (against its velocity), 20 m off.
    q = after * (rel_pos[0] @ after) / (after @ after) - rel_pos[0]
    assert q @ v_other[0] < 0.0
    assert np.linalg.norm(q) == pytest.approx(20.0, abs=1e-9)
    # The right leg would have run along with it, ahead of it.
    assert (row(0.0, 10.0) + u)[0, 0] < v_other[0, 0]


vec = st.tuples(st.floats(-20.0, 20.0), st.floats(-20.0, 20.0))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(pos=st.tuples(st.floats(-120.0, 120.0), st.floats(-120.0, 120.0)), vel=vec, other=vec,
       radius=st.floats(16.0, 40.0))
def test_after_the_change_the_relative_velocity_leaves_the_obstacle(
    pos: tuple[float, float], vel: tuple[float, float], other: tuple[float, float], radius: float,
) -> None:
    rel_pos, rel_vel, r = row(*pos), row(*vel), np.array([radius])
    assume(float(np.hypot(*pos)) > radius * 1.01)
    assume(bool(inside_obstacle(rel_pos, rel_vel, r, 10.0)[0]))
    u = smallest_change(rel_pos, rel_vel, r, 10.0, row(*other))
    assert np.isfinite(u).all()
    assert not inside_obstacle(rel_pos, rel_vel + 1.001 * u, r * 0.999, 10.0)[0]


def fleet(pos: list[list[float]], vel: list[list[float]], goals: list[list[float]],
          travelled: list[float], ids: list[int] | None = None) -> FleetInput:
    n = len(pos)
    z = np.full((n, 1), 20.0)
    return FleetInput(
        ids=np.array(ids or list(range(1, n + 1)), dtype=np.int64),
        pos=np.hstack([np.array(pos, dtype=float), z]),
        vel=np.hstack([np.array(vel, dtype=float), np.zeros((n, 1))]),
        goals=np.hstack([np.array(goals, dtype=float), z]),
        travelled_m=np.array(travelled, dtype=float),
    )


def head_on(travelled: list[float], ids: list[int] | None = None) -> FleetInput:
    # 110 m apart at 10 m/s each: a conflict 5.5 s ahead, not yet tight (4 s, 20 m).
    return fleet([[0.0, 0.0], [110.0, 0.0]], [[10.0, 0.0], [-10.0, 0.0]],
                 [[900.0, 0.0], [-900.0, 0.0]], travelled, ids)


def test_algorithm1_picks_who_gives_way_the_other_keeps_its_line() -> None:
    out = Planner(CFG).step(head_on([100.0, 300.0]), 0.1)
    assert out.yielding.tolist() == [True, False]
    assert out.f_uav[1].tolist() == [0.0, 0.0, 0.0]
    assert abs(out.v_cmd[1, 1]) < 1e-9 and out.v_cmd[1, 0] < 0.0
    assert out.v_cmd[0, 1] > 0.0  # the yielder turns off its line (the side of the test above)


@pytest.mark.parametrize("ids", [[1, 2], [2, 1], [7, 3]])
def test_a_tie_gives_way_by_the_lower_id(ids: list[int]) -> None:
    out = Planner(CFG).step(head_on([200.0, 200.5], ids), 0.1)
    lower = int(np.argmin(ids))
    assert out.yielding.tolist() == [i == lower for i in range(2)]


def test_uavs_whose_courses_pass_clear_do_not_push_each_other() -> None:
    # Parallel lanes 60 m apart, flying the same way: no conflict, no push (classic: a push).
    f = fleet([[0.0, 0.0], [0.0, 60.0]], [[10.0, 0.0], [10.0, 0.0]],
              [[900.0, 0.0], [900.0, 60.0]], [100.0, 300.0])
    out = Planner(CFG).step(f, 0.1)
    assert out.yielding.tolist() == [False, False]
    assert np.all(out.f_uav == 0.0)
    classic = Planner(CLASSIC).step(f, 0.1)
    assert classic.yielding.tolist() == [True, False]
    assert np.linalg.norm(classic.f_uav[0]) > 0.0


def test_a_give_way_into_an_obstacle_push_is_refused_for_the_classic_push() -> None:
    f = head_on([100.0, 300.0])
    free = Planner(CFG).step(f, 0.1)
    assert not np.allclose(free.f_uav[0], Planner(CLASSIC).step(f, 0.1).f_uav[0])
    assert free.v_cmd[0, 1] > 0.0  # the give-way turns it north
    # An obstacle north-east of the yielder, 17.5 m off its disk, pushes it south-west at
    # 2.4 m/s: the turn north is refused.
    obstacles = Obstacles(np.array([[25.0, 28.0]]), np.array([20.0]))
    out = Planner(CFG, obstacles).step(f, 0.1)
    classic = Planner(CLASSIC, obstacles).step(f, 0.1)
    assert out.f_obstacle[0, 1] < 0.0
    assert np.linalg.norm(out.f_obstacle[0]) > GIVE_WAY_VETO_PUSH_MPS
    np.testing.assert_array_equal(out.f_uav, classic.f_uav)
    assert out.yielding.tolist() == [True, False]


def test_an_obstacle_at_the_edge_of_its_band_does_not_veto_the_give_way() -> None:
    # 47 m off its disk (band t = 50 m) it pushes at 0.01 m/s: the give-way stands. The veto
    # used to fly the classic push here, 100 m/s at 50 m, and a crossing yielder backed off.
    f = head_on([100.0, 300.0])
    obstacles = Obstacles(np.array([[50.0, 45.0]]), np.array([20.0]))
    out = Planner(CFG, obstacles).step(f, 0.1)
    classic = Planner(CLASSIC, obstacles).step(f, 0.1)
    assert 0.0 < np.linalg.norm(out.f_obstacle[0]) < 0.05
    assert not np.allclose(out.f_uav[0], classic.f_uav[0])
    assert out.v_cmd[0, 1] > 0.0  # the give-way's turn north, towards the obstacle's side
    # The obstacle priority still takes off the part towards the obstacle (no UAV push
    # into it), so the change is the free one less that part, never more towards it.
    free = Planner(CFG).step(f, 0.1)
    to_obs = np.array([50.0, 45.0]) / np.hypot(50.0, 45.0)
    assert out.f_uav[0, :2] @ to_obs <= free.f_uav[0, :2] @ to_obs + 1e-9
    with pytest.MonkeyPatch.context() as mp:  # a veto of any push: the classic push again
        mp.setattr(planner_module, "GIVE_WAY_VETO_PUSH_MPS", 0.0)
        vetoed = Planner(CFG, obstacles).step(f, 0.1)
    np.testing.assert_array_equal(vetoed.f_uav, classic.f_uav)


def test_the_yielder_returns_to_its_line_once_the_conflict_is_resolved() -> None:
    # Offset 40 m sideways already (beyond 30 m + 5 m): the same head-on gives no change.
    f = fleet([[0.0, 0.0], [110.0, 40.0]], [[10.0, 0.0], [-10.0, 0.0]],
              [[900.0, 0.0], [-900.0, 40.0]], [100.0, 300.0])
    out = Planner(CFG).step(f, 0.1)
    assert out.yielding.tolist() == [False, False]
    assert abs(out.v_cmd[0, 1]) < 1e-9


def test_one_change_for_several_meets_each_half_plane_not_their_sum() -> None:
    # Row 0: one side, its own change exactly. Row 1: two at right angles, the corner (their
    # sum too). Row 2: the same change twice, once (the sum doubles it). Row 3: opposed
    # changes, a compromise (the sum cancels to nothing). Row 4: no side, nothing.
    rows = np.array([0, 1, 1, 2, 2, 3, 3])
    u = np.array([[0.3, -1.7], [2.0, 0.0], [0.0, 1.0], [1.5, 0.0], [1.5, 0.0],
                  [1.0, 0.0], [-1.0, 0.2]])
    out = combined_change(rows, u, 5)
    np.testing.assert_array_equal(out[0], [0.3, -1.7])
    np.testing.assert_allclose(out[1], [2.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(out[2], [1.5, 0.0], atol=1e-12)
    assert np.hypot(*out[3]) > 0.5
    np.testing.assert_array_equal(out[4], [0.0, 0.0])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-1.2, 1.2), st.floats(0.5, 5.0)), min_size=2, max_size=6))
def test_changes_within_a_right_angle_are_all_met(sides: list[tuple[float, float]]) -> None:
    # Half-planes whose normals lie within 90 degrees of each other always share points, and
    # the projection reaches one (to a tenth of the smallest change) in GIVE_WAY_PASSES rounds.
    ang = np.array([a for a, _ in sides]) * 0.5
    size = np.array([s for _, s in sides])
    u = np.stack([np.cos(ang), np.sin(ang)], axis=-1) * size[:, None]
    out = combined_change(np.zeros(len(sides), dtype=np.int64), u, 1)
    met = out[0] @ (u / size[:, None]).T
    assert np.all(met >= size - 0.1 * size.min())


def test_a_converging_ring_gives_way_with_one_change_per_uav() -> None:
    # Four UAVs 50 m from a common centre at 10 m/s, each bound 500 m through it: every one
    # is in three transit pairs at once (71 m and 100 m apart, 5 s from the centre: not yet
    # tight). Each yielder's change meets its pairs' half-planes at once; the classic push
    # of those pairs (velocity_yield off) is not what it flies.
    ring = [[50.0, 0.0], [0.0, 50.0], [-50.0, 0.0], [0.0, -50.0]]
    pos = [[x, y] for x, y in ring]
    vel = [[-x / 5.0, -y / 5.0] for x, y in ring]
    goals = [[-10.0 * x, -10.0 * y] for x, y in ring]
    f = fleet(pos, vel, goals, [10.0, 20.0, 30.0, 40.0])
    out = Planner(CFG).step(f, 0.1)
    classic = Planner(dataclasses.replace(CFG, velocity_yield=False)).step(f, 0.1)
    assert out.yielding.tolist() == [True, True, True, False]  # the longest flown passes
    assert not np.allclose(out.v_cmd, classic.v_cmd)

    def summed(rows: np.ndarray, u: np.ndarray, n: int) -> np.ndarray:
        total = np.zeros((n, 2))
        np.add.at(total, rows, u)
        return total

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pairs_module, "combined_change", summed)
        added = Planner(CFG).step(f, 0.1)
    # UAV 0 yields to all three, and two of its changes point much the same way: one change
    # for both is 9.9 m/s, their sum 17.2 m/s. UAV 2 has a single change: the same either way.
    size, size_added = np.hypot(*out.f_uav[0, :2]), np.hypot(*added.f_uav[0, :2])
    assert size < 0.7 * size_added
    np.testing.assert_array_equal(out.f_uav[2], added.f_uav[2])


def late_crossing(tmp_path: Path, late_s: float, veto_mps: float | None = None) -> float:
    """The fault-matrix crossing flown in simulation with UAV 2 ``late_s`` late: its duration."""
    # UAV 2 starts late_s x v_max further back, already at the cruise height, as if it had
    # taken off that much later; a 60 m yield tie makes UAV 1 the yielder in every flight.
    back = -150.0 - CFG.max_speed_mps * late_s
    text = (CROSSING.replace("east_m = 150.0, north_m = -150.0, up_m = 0.0",
                             f"east_m = 150.0, north_m = {back}, up_m = 10.0")
            .replace("up_m = 0.0 }", "up_m = 10.0 }"))
    src = tmp_path / f"late-{late_s:g}.toml"
    src.write_text(text + "\n[planner]\nyield_tie_m = 60.0\n\n[sim]\nduration_s = 200.0\n")
    if veto_mps is None:
        res = run_simulation(load_config(src))
    else:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(planner_module, "GIVE_WAY_VETO_PUSH_MPS", veto_mps)
            res = run_simulation(load_config(src))
    assert res.report["system"]["all_reached"] and res.report["system"]["danger_entries"] == 0
    assert res.yielded.tolist() == [True, False]
    return float(res.report["system"]["duration_s"])


@pytest.mark.parametrize("late_s", [3.0, 4.0])
def test_a_crossing_met_at_the_same_moment_costs_the_yielder_a_slowdown_not_a_retreat(
        tmp_path: Path, late_s: float) -> None:
    # Met at the same moment, the yielder slows and passes behind: 48.7 and 49.7 s against
    # 45.8 s on time. The veto of any obstacle push, however weak (0.1 m/s at the edge of the
    # band), flew the classic push of the pair instead, and it backed off 25 m: 54.1, 56.9 s.
    on_time = late_crossing(tmp_path, 0.0)
    assert on_time == pytest.approx(45.8, abs=0.5)
    late = late_crossing(tmp_path, late_s)
    assert late <= on_time + late_s + 1.5, (late, on_time)
    assert late_crossing(tmp_path, late_s, veto_mps=0.0) > on_time + late_s + 4.0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_the_refused_push_is_the_classic_push_of_the_same_pairs(seed: int) -> None:
    # 30 UAVs in 400 m, some on their goals, some holding or settled: what GiveWay.push
    # flies for every row, added to the push of the pairs not giving way, is the push
    # of all pairs without the give-way (summed in another order: to rounding).
    rng = np.random.default_rng(seed)
    n = 30
    p = rng.uniform(0.0, 400.0, (n, 2))
    vel = rng.uniform(-10.0, 10.0, (n, 2))
    goals = p + rng.uniform(-300.0, 300.0, (n, 2))
    goals[:6] = p[:6] + rng.uniform(-10.0, 10.0, (6, 2))
    d_goal = np.hypot(*(goals - p).T)
    to_goal = (goals - p) / np.maximum(d_goal, 1e-9)[:, None]
    ids = np.arange(1, n + 1, dtype=np.int64)
    a, b = (x.astype(np.int64) for x in np.triu_indices(n, 1))
    z0 = np.zeros(0, dtype=np.int64)
    cand = Candidates(ids, p.copy(), 1e9, a, b, 0.0, z0, z0, False)
    active = rng.uniform(size=n) > 0.1
    holding = np.zeros(n, dtype=bool)
    holding[:2] = True
    settled = np.zeros(n, dtype=bool)
    settled[2:4] = True
    args = (cand, p, ids, rng.uniform(0.0, 1000.0, n), active, np.zeros(n), vel, d_goal,
            holding, settled, np.full(n, 20.0), None, 10.0 * to_goal)
    f_on, _, _, _, give = pairs_module.uav_forces(CFG, *args)
    f_off, _, _, _, none = pairs_module.uav_forces(CLASSIC, *args)
    assert none is None
    if give is None:
        np.testing.assert_array_equal(f_on, f_off)
        return
    everywhere = give.push(np.ones(n, dtype=bool))
    np.testing.assert_allclose(f_on + everywhere, f_off, rtol=1e-9, atol=1e-9)
    # Only the rows asked for: the others' push is zero.
    half = np.arange(n) % 2 == 0
    np.testing.assert_array_equal(give.push(half)[~half], 0.0)
    np.testing.assert_allclose(give.push(half)[half], everywhere[half], rtol=1e-12, atol=1e-12)
