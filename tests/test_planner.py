"""The planner against the spec: forces are gradients, limits hold, Algorithms 1 and 2 decide."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from companion.apf.safety import shape_velocity, slide, speed_cap
from companion.config import PlannerConfig
from companion.planner import (
    FleetInput,
    Obstacles,
    Planner,
    attraction,
    obstacle_potential,
    obstacle_repulsion_magnitude,
    uav_potential,
    uav_repulsion_magnitude,
)

# The classic push of [5]-[6] for every yielder: these tests take its mechanics apart (who is
# pushed, how hard, the escape, the filter). In transit the default gives way by a velocity
# change instead, on the same choice of yielder: tests/test_giveway.py.
CFG = PlannerConfig(velocity_yield=False)


def fleet(pos: list[list[float]], goals: list[list[float]], **kw: object) -> FleetInput:
    p = np.array(pos, dtype=float)
    n = p.shape[0]
    if p.shape[1] == 2:
        p = np.concatenate([p, np.full((n, 1), 20.0)], axis=1)
    g = np.array(goals, dtype=float)
    if g.shape[1] == 2:
        g = np.concatenate([g, np.full((n, 1), 20.0)], axis=1)
    args: dict[str, object] = {
        "ids": np.arange(1, n + 1, dtype=np.int64),
        "pos": p,
        "vel": np.zeros((n, 3)),
        "goals": g,
        "travelled_m": np.zeros(n),
    }
    args.update(kw)
    return FleetInput(**args)  # type: ignore[arg-type]


# -- forces are minus the gradient of their potentials ---------------------------------------


@pytest.mark.parametrize("d", [16.0, 20.0, 40.0, 80.0, 110.0, 114.9])
def test_uav_force_is_minus_gradient_of_potential(d: float) -> None:
    cfg = dataclasses.replace(CFG, max_repulsion_mps=1e12)
    r = np.array([cfg.danger_radius_m])
    h = 1e-5
    dU = (uav_potential(cfg, np.array([d + h]), r) - uav_potential(cfg, np.array([d - h]), r)) / (2 * h)
    f = uav_repulsion_magnitude(cfg, np.array([d]), r)
    assert f[0] == pytest.approx(-dU[0], rel=1e-4)
    assert f[0] > 0.0


@pytest.mark.parametrize("form", ["clearance", "paper"])
@pytest.mark.parametrize("c", [0.5, 2.0, 10.0, 30.0, 49.0])
def test_obstacle_force_is_minus_gradient_of_potential(form: str, c: float) -> None:
    cfg = dataclasses.replace(CFG, max_repulsion_mps=1e12, obstacle_form=form)  # type: ignore[arg-type]
    r_o = np.array([30.0])
    d = 30.0 + c
    h = 1e-6
    U = obstacle_potential
    dU = (U(cfg, np.array([d + h]), r_o) - U(cfg, np.array([d - h]), r_o)) / (2 * h)
    f = obstacle_repulsion_magnitude(cfg, np.array([d]), r_o)
    assert f[0] == pytest.approx(-dU[0], rel=1e-4)


def test_attraction_is_minus_gradient_inside_and_constant_outside() -> None:
    p = np.array([[0.0, 0.0], [0.0, 0.0]])
    g = np.array([[30.0, 0.0], [300.0, 400.0]])
    f = attraction(CFG, p, g)
    assert np.allclose(f[0], CFG.attraction_gain_per_s * g[0])
    assert np.linalg.norm(f[1]) == pytest.approx(CFG.attraction_gain_per_s * CFG.goal_radius_m)
    assert np.allclose(f[1] / np.linalg.norm(f[1]), g[1] / 500.0)


def test_forces_vanish_outside_warning_ranges_and_grow_inward() -> None:
    r = np.full(4, CFG.danger_radius_m)
    d = np.array([CFG.danger_radius_m + CFG.warning_band_m + 0.01, 200.0, 60.0, 30.0])
    f = uav_repulsion_magnitude(CFG, d, r)
    assert f[0] == 0.0 and f[1] == 0.0
    assert 0.0 < f[2] < f[3]
    r_o = np.full(3, 30.0)
    d_o = np.array([30.0 + CFG.obstacle_warning_band_m + 0.01, 60.0, 40.0])
    fo = obstacle_repulsion_magnitude(CFG, d_o, r_o)
    assert fo[0] == 0.0 and 0.0 < fo[1] < fo[2]


def test_corrected_uav_potential_is_zero_at_outer_edge_and_unbounded_at_danger_edge() -> None:
    r = np.array([CFG.danger_radius_m])
    R = CFG.danger_radius_m + CFG.warning_band_m
    assert uav_potential(CFG, np.array([R]), r)[0] == pytest.approx(0.0, abs=1e-12)
    assert uav_potential(CFG, np.array([CFG.danger_radius_m + 1e-3]), r)[0] > 1e9


def test_clearance_form_is_unbounded_at_danger_edge_but_printed_form_is_finite() -> None:
    r_o = np.array([30.0])
    at_edge = np.array([30.0 + 1e-4])
    assert obstacle_potential(CFG, at_edge, r_o)[0] > 1e9
    paper = dataclasses.replace(CFG, obstacle_form="paper")
    assert obstacle_potential(paper, at_edge, r_o)[0] < 1e3


# -- finite everywhere ------------------------------------------------------------------------


def test_coincident_vehicles_and_vehicle_inside_obstacle_give_finite_capped_commands() -> None:
    obs = Obstacles(np.array([[0.0, 0.0]]), np.array([30.0]))
    planner = Planner(CFG, obs)
    f = fleet([[0.0, 0.0], [0.0, 0.0], [10.0, 0.0], [500.0, 500.0]],
              [[900.0, 0.0], [-900.0, 0.0], [900.0, 10.0], [500.0, 900.0]])
    out = planner.step(f, 0.1)
    for arr in (out.v_cmd, out.f_uav, out.f_obstacle, out.f_attract):
        assert np.all(np.isfinite(arr))
    assert np.all(np.linalg.norm(out.f_uav[:, :2], axis=1) <= 2 * CFG.max_repulsion_mps + 1e-9)
    # Coincident vehicles are pushed apart in opposite, deterministic directions.
    again = Planner(CFG, obs).step(f, 0.1)
    assert np.array_equal(out.v_cmd, again.v_cmd)


def test_distance_zero_to_obstacle_centre_is_finite() -> None:
    obs = Obstacles(np.array([[0.0, 0.0]]), np.array([30.0]))
    out = Planner(CFG, obs).step(fleet([[0.0, 0.0]], [[100.0, 0.0]]), 0.1)
    assert np.all(np.isfinite(out.v_cmd))
    assert np.linalg.norm(out.f_obstacle) == pytest.approx(CFG.max_repulsion_mps)


# -- Algorithm 1 ------------------------------------------------------------------------------


def crossing(travelled: list[float], ids: list[int] | None = None) -> tuple[Planner, FleetInput]:
    # Two UAVs 60 m apart (inside the warning ring, outside the mutual-yield distance), at
    # right angles; velocities zero so the closest-approach test stays quiet.
    f = fleet([[0.0, 0.0], [60.0, 0.0]], [[0.0, 900.0], [60.0, -900.0]],
              travelled_m=np.array(travelled))
    if ids is not None:
        f = dataclasses.replace(f, ids=np.array(ids, dtype=np.int64))
    return Planner(CFG), f


def test_algorithm1_shorter_travelled_distance_yields_the_other_keeps_course() -> None:
    planner, f = crossing([100.0, 300.0])
    out = planner.step(f, 0.1)
    assert out.yielding.tolist() == [True, False]
    assert np.linalg.norm(out.f_uav[0]) > 0.0
    assert np.linalg.norm(out.f_uav[1]) == 0.0
    planner, f = crossing([300.0, 100.0])
    out = planner.step(f, 0.1)
    assert out.yielding.tolist() == [False, True]


@pytest.mark.parametrize("ids", [[1, 2], [2, 1], [7, 42], [42, 7]])
def test_algorithm1_tie_goes_to_lower_id_whatever_the_order(ids: list[int]) -> None:
    planner, f = crossing([200.0, 200.5], ids)
    out = planner.step(f, 0.1)
    low = int(np.argmin(ids))
    assert out.yielding.tolist() == [k == low for k in range(2)]


def test_mutual_yield_when_tight_and_symmetric_baseline() -> None:
    # 18 m apart, inside the tight distance (20 m): both yield; at 25 m only Algorithm 1's.
    f = fleet([[0.0, 0.0], [18.0, 0.0]], [[0.0, 900.0], [18.0, -900.0]],
              travelled_m=np.array([100.0, 300.0]))
    assert Planner(CFG).step(f, 0.1).yielding.tolist() == [True, True]
    wider = fleet([[0.0, 0.0], [25.0, 0.0]], [[0.0, 900.0], [25.0, -900.0]],
                  travelled_m=np.array([100.0, 300.0]))
    assert Planner(CFG).step(wider, 0.1).yielding.tolist() == [True, False]
    off = dataclasses.replace(CFG, mutual_yield_distance_m=0.0, mutual_yield_time_s=0.0)
    assert Planner(off).step(f, 0.1).yielding.tolist() == [True, False]
    _, f2 = crossing([100.0, 300.0])
    sym = dataclasses.replace(CFG, yield_rule="symmetric")
    assert Planner(sym).step(f2, 0.1).yielding.tolist() == [True, True]


def test_mutual_yield_on_predicted_closest_approach_inside_danger_radius() -> None:
    # 90 m apart, head-on at 10 m/s each: CPA 0 m in 4.5 s... and at 70 m, 3.5 s < 4 s.
    vel = np.array([[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]])
    far = fleet([[0.0, 0.0], [90.0, 0.0]], [[900.0, 0.0], [-900.0, 0.0]],
                travelled_m=np.array([100.0, 300.0]), vel=vel)
    near = fleet([[0.0, 0.0], [70.0, 0.0]], [[900.0, 0.0], [-900.0, 0.0]],
                 travelled_m=np.array([100.0, 300.0]), vel=vel)
    assert Planner(CFG).step(far, 0.1).yielding.tolist() == [True, False]
    assert Planner(CFG).step(near, 0.1).yielding.tolist() == [True, True]


def test_vehicle_that_cannot_act_never_yields_and_the_other_does() -> None:
    planner, f = crossing([100.0, 300.0])
    f = dataclasses.replace(f, controllable=np.array([False, True]))
    out = planner.step(f, 0.1)
    assert out.yielding.tolist() == [False, True]
    assert np.all(out.v_cmd[0] == 0.0)


def _starve(cfg: PlannerConfig, seconds: float, goal1: list[float]) -> Planner:
    """Hold UAV 1 still (no progress) for ``seconds`` while UAV 2 flies on, far away."""
    planner = Planner(cfg)
    for k in range(round(seconds * 10)):
        far = fleet([[0.0, 0.0], [5000.0, 0.1 * k]], [goal1, [5000.0, 900.0]])
        planner.step(far, 0.1)
    return planner


def _meet(planner: Planner, north_m: float = 0.0) -> list[bool]:
    # As in crossing(): UAV 1 has flown less and would yield by Algorithm 1.
    f = fleet([[0.0, north_m], [60.0, north_m]], [[0.0, 900.0], [60.0, -900.0]],
              travelled_m=np.array([100.0, 300.0]))
    out: list[bool] = planner.step(f, 0.1).yielding.tolist()
    return out


def test_overdue_uav_goes_first_and_gives_it_up_after_progress() -> None:
    assert _meet(_starve(CFG, CFG.overdue_after_s - 1.0, [0.0, 900.0])) == [True, False]
    planner = _starve(CFG, CFG.overdue_after_s + 1.0, [0.0, 900.0])
    assert _meet(planner) == [False, True]  # overdue: the other steps aside
    assert _meet(planner, CFG.overdue_release_m - 5.0) == [False, True]  # not yet released
    assert _meet(planner, CFG.overdue_release_m + 5.0) == [True, False]  # Algorithm 1 again


def test_overdue_rule_off_and_not_raised_near_the_goal() -> None:
    off = dataclasses.replace(CFG, overdue_after_s=0.0)
    assert _meet(_starve(off, 40.0, [0.0, 900.0])) == [True, False]
    # Within 2 r_g of its goal the right of way at the goals decides, not the waiting time.
    near = _starve(CFG, 40.0, [0.0, 1.5 * CFG.goal_radius_m])
    assert _meet(near) == [True, False]


@pytest.mark.parametrize("first_still", [1, 2])
def test_of_two_overdue_uavs_the_one_waiting_longer_goes_first(first_still: int) -> None:
    planner = Planner(CFG)
    goals = [[0.0, 900.0], [5000.0, 900.0]]
    for k in range(round((CFG.overdue_after_s + 10.0) * 10)):
        # One UAV never moves; the other flies on for its first 10 s, then stands still too.
        y = 0.1 * min(k, 100)
        pos = [[0.0, 0.0], [5000.0, y]] if first_still == 1 else [[0.0, y], [5000.0, 0.0]]
        planner.step(fleet(pos, goals), 0.1)
    # Both overdue now, 10 s apart; same goals (a new goal would reset the clock), 60 m apart.
    # The one waiting longer has flown less: Algorithm 1 alone would make it yield.
    travelled = [100.0, 300.0] if first_still == 1 else [300.0, 100.0]
    f = fleet([[0.0, 0.0], [60.0, 0.0]], goals, travelled_m=np.array(travelled))
    y1, y2 = planner.step(f, 0.1).yielding.tolist()
    assert (y1, y2) == ((False, True) if first_still == 1 else (True, False))


def test_stale_vehicle_radius_grows_its_repulsion() -> None:
    f = fleet([[0.0, 0.0], [130.0, 0.0]], [[0.0, 900.0], [130.0, -900.0]],
              travelled_m=np.array([100.0, 300.0]), controllable=np.array([True, False]))
    assert np.linalg.norm(Planner(CFG).step(f, 0.1).f_uav[0]) == 0.0
    grown = dataclasses.replace(f, extra_radius_m=np.array([0.0, 30.0]))
    assert np.linalg.norm(Planner(CFG).step(grown, 0.1).f_uav[0]) > 0.0


def test_communication_range_limits_neighbours() -> None:
    _, f = crossing([100.0, 300.0])
    short = dataclasses.replace(CFG, communication_range_m=50.0)
    assert Planner(short).step(f, 0.1).yielding.tolist() == [False, False]


# -- Algorithm 2 ------------------------------------------------------------------------------


def collinear(d: float, r_o: float = 30.0, cfg: PlannerConfig = CFG) -> tuple[Planner, FleetInput]:
    obs = Obstacles(np.array([[d, 0.0]]), np.array([r_o]))
    return Planner(cfg, obs), fleet([[0.0, 0.0]], [[d + 200.0, 0.0]])


def heading_deg(v: np.ndarray) -> float:
    return math.degrees(math.atan2(v[1], v[0]))


def test_algorithm2_theta_below_phi_rotates_by_theta_attraction_only() -> None:
    # d = 70 m, r_o = 30 m: theta = asin(30/70) = 25.4 deg <= phi = 30 deg.
    planner, f = collinear(70.0)
    out = planner.step(f, 0.1)
    assert out.escaping[0]
    theta = math.degrees(math.asin(30.0 / 70.0))
    # The first command starts from rest (heading free), so it shows the escape direction.
    assert abs(heading_deg(out.v_cmd[0])) == pytest.approx(theta, abs=0.01)


def test_algorithm2_theta_above_phi_rotates_by_phi_plus_repulsion() -> None:
    # d = 50 m, r_o = 30 m: theta = 36.9 deg > phi: omega = phi, f = rot(f_a) + f_o. The
    # obstacle's edge is 20 m ahead, so the safety filter's slide would trim the part of f
    # that closes on it faster than its stopping distance allows: off, to see Algorithm 2's f.
    planner, f = collinear(50.0, cfg=dataclasses.replace(CFG, safety_slide=False))
    out = planner.step(f, 0.1)
    assert out.escaping[0]
    fa = out.f_attract[0, :2]
    rot = np.radians(-CFG.max_turn_deg)  # fixed side when exactly collinear: right (clockwise)
    expect = np.array([fa[0] * math.cos(rot) - fa[1] * math.sin(rot),
                       fa[0] * math.sin(rot) + fa[1] * math.cos(rot)]) + out.f_obstacle[0, :2]
    assert heading_deg(out.v_cmd[0]) == pytest.approx(heading_deg(expect), abs=0.01)


def test_algorithm2_side_follows_goal_and_is_sticky() -> None:
    obs = Obstacles(np.array([[70.0, 0.0]]), np.array([30.0]))
    planner = Planner(CFG, obs)
    # Goal slightly left of the line UAV -> obstacle: turn left (positive heading).
    out = planner.step(fleet([[0.0, 0.0]], [[270.0, 5.0]]), 0.1)
    assert out.escaping[0] and heading_deg(out.v_cmd[0]) > 0.0
    # Next tick the UAV has drifted so the goal now lies right of the line UAV -> obstacle,
    # but the side is kept until the obstacle is passed (no dithering).
    to_t, to_g = np.array([69.5, 2.0]), np.array([269.5, 7.0])
    assert to_t[0] * to_g[1] - to_t[1] * to_g[0] < 0.0
    out2 = planner.step(fleet([[0.5, -2.0]], [[270.0, 5.0]]), 0.1)
    assert out2.escaping[0] and planner._mem.side[0] == 1


def test_no_escape_when_disabled_or_not_collinear() -> None:
    planner, f = collinear(70.0)
    off = Planner(dataclasses.replace(CFG, escape_enabled=False), planner.obstacles)
    assert not off.step(f, 0.1).escaping[0]
    obs = Obstacles(np.array([[70.0, 60.0]]), np.array([30.0]))
    assert not Planner(CFG, obs).step(fleet([[0.0, 0.0]], [[270.0, 0.0]]), 0.1).escaping[0]


def test_head_on_uavs_trigger_escape_for_the_yielder() -> None:
    f = fleet([[0.0, 0.0], [100.0, 0.0]], [[600.0, 0.0], [-500.0, 0.0]],
              travelled_m=np.array([0.0, 0.0]))
    out = Planner(CFG).step(f, 0.1)
    assert out.yielding.tolist() == [True, False]
    assert out.escaping.tolist() == [True, False]
    assert out.escape_target[0] == -2 - 1  # the UAV in row 1


# -- output shaping: the limits hold for every output -----------------------------------------

coord = st.floats(-400.0, 400.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    pos=hnp.arrays(np.float64, (4, 2), elements=coord),
    goals=hnp.arrays(np.float64, (4, 2), elements=coord),
    prev=hnp.arrays(np.float64, (4, 2), elements=st.floats(-10.0, 10.0)),
    travelled=hnp.arrays(np.float64, (4,), elements=st.floats(0.0, 500.0)),
)
def test_every_output_obeys_turn_accel_and_speed_limits(
    pos: np.ndarray, goals: np.ndarray, prev: np.ndarray, travelled: np.ndarray
) -> None:
    obs = Obstacles(np.array([[0.0, 0.0], [150.0, -100.0]]), np.array([30.0, 20.0]))
    planner = Planner(CFG, obs)
    dt = 0.1
    f0 = fleet(pos.tolist(), goals.tolist(), travelled_m=travelled,
               vel=np.concatenate([prev, np.zeros((4, 1))], axis=1))
    v_prev = planner.step(f0, dt).v_cmd
    # Second tick from the first tick's command: limits are relative to it.
    moved = pos + v_prev[:, :2] * dt
    f1 = dataclasses.replace(f0, pos=np.concatenate([moved, np.full((4, 1), 20.0)], axis=1))
    out = planner.step(f1, dt)
    v = out.v_cmd[:, :2]
    vp = v_prev[:, :2]
    dv = np.linalg.norm(v - vp, axis=1)
    assert np.all(dv <= CFG.max_accel_mps2 * dt + 1e-9)
    speed = np.linalg.norm(v, axis=1)
    assert np.all(speed <= CFG.max_speed_mps + 1e-9)
    sp = np.linalg.norm(vp, axis=1)
    moving = (sp > 0.1) & (speed > 1e-6)
    dh = np.abs((np.arctan2(v[:, 1], v[:, 0]) - np.arctan2(vp[:, 1], vp[:, 0]) + np.pi)
                % (2 * np.pi) - np.pi)
    assert np.all(dh[moving] <= CFG.max_turn_rad * dt + 1e-9)
    assert np.all(np.isfinite(out.v_cmd))
    assert np.all(np.abs(out.v_cmd[:, 2]) <= CFG.max_climb_mps + 1e-9)


def _shape_by_angles(cfg: PlannerConfig, f: np.ndarray, base: np.ndarray, dt: float,
                     lo: np.ndarray) -> np.ndarray:
    """Spec 1-3 with headings as angles: the clamp, the turn limit and the braking projection."""
    speed = np.hypot(f[:, 0], f[:, 1])
    h_des = np.arctan2(f[:, 1], f[:, 0])
    h_prev = np.arctan2(base[:, 1], base[:, 0])
    dh = (h_des - h_prev + math.pi) % (2.0 * math.pi) - math.pi
    max_dh = cfg.max_turn_rad * dt
    moving = np.hypot(base[:, 0], base[:, 1]) > 0.1
    h = np.where(moving, h_prev + np.clip(dh, -max_dh, max_dh), h_des)
    err = np.abs((h_des - h + math.pi) % (2.0 * math.pi) - math.pi)
    lo = np.where(err > math.radians(cfg.brake_angle_deg), 0.0, lo)
    s = np.minimum(np.maximum(speed * np.maximum(np.cos(err), 0.0), lo), cfg.max_speed_mps)
    return np.stack([np.cos(h) * s, np.sin(h) * s], axis=-1)


@settings(max_examples=200, deadline=None)
@given(
    f=hnp.arrays(np.float64, (6, 2), elements=st.floats(-40.0, 40.0)),
    base=hnp.arrays(np.float64, (6, 2), elements=st.floats(-10.0, 10.0)),
    far=hnp.arrays(np.bool_, (6,)),
)
def test_turn_limit_by_unit_vectors_is_the_spec_turn_by_angles(
    f: np.ndarray, base: np.ndarray, far: np.ndarray
) -> None:
    # shape_velocity turns headings as unit vectors; the spec states the turn in angles.
    # Before the acceleration limit (a huge one here) both give the same command.
    cfg = dataclasses.replace(CFG, max_accel_mps2=1e9)
    dt = 0.1
    d_goal = np.where(far, 500.0, 10.0)
    n = f.shape[0]
    got = shape_velocity(cfg, f, d_goal, base, base, np.ones(n, dtype=bool), dt,
                         np.zeros(n, dtype=bool))
    lo = np.where(d_goal <= cfg.goal_radius_m, 0.0, cfg.min_speed_mps)
    want = _shape_by_angles(cfg, f, base, dt, lo)
    # Where the resultant sits on the brake angle the two roundings may fall either side.
    speed = np.hypot(f[:, 0], f[:, 1])
    err_margin = np.abs(np.abs(np.arctan2(f[:, 1], f[:, 0]) - np.arctan2(base[:, 1], base[:, 0]))
                        - math.radians(cfg.brake_angle_deg)) > 1e-6
    ok = err_margin | (speed == 0.0)
    np.testing.assert_allclose(got[ok], want[ok], atol=1e-9)


def test_repulsion_with_one_radius_equals_the_per_pair_radii() -> None:
    d = np.array([0.0, 10.0, 15.0, 15.5, 40.0, 114.9, 115.0, 200.0])
    for form in ("corrected", "paper"):
        cfg = dataclasses.replace(CFG, uav_repulsion_form=form)
        per_pair = uav_repulsion_magnitude(cfg, d, np.full(d.shape, cfg.danger_radius_m))
        one = uav_repulsion_magnitude(cfg, d, cfg.danger_radius_m)
        assert np.array_equal(one, per_pair)


def test_speed_floor_holds_while_cruising_and_is_released_inside_goal_radius() -> None:
    planner = Planner(CFG)
    f = fleet([[0.0, 0.0]], [[1000.0, 0.0]], vel=np.array([[10.0, 0.0, 0.0]]))
    for _ in range(5):
        out = planner.step(f, 0.1)
    assert np.linalg.norm(out.v_cmd[0, :2]) >= CFG.min_speed_mps
    near = Planner(CFG)
    g = fleet([[0.0, 0.0]], [[10.0, 0.0]], vel=np.array([[2.0, 0.0, 0.0]]))
    for _ in range(20):
        o2 = near.step(g, 0.1)
    assert np.linalg.norm(o2.v_cmd[0, :2]) == pytest.approx(CFG.attraction_gain_per_s * 10.0, rel=1e-6)


def test_arrival_holds_with_zero_velocity() -> None:
    planner = Planner(CFG)
    f = fleet([[0.0, 0.0]], [[1.0, 0.0]])
    out = planner.step(f, 0.1)
    assert out.arrived[0]
    assert np.all(out.v_cmd[0, :2] == 0.0)


def test_deterministic_same_state_same_setpoints() -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 300, (30, 2)).tolist()
    goals = rng.uniform(0, 300, (30, 2)).tolist()
    obs = Obstacles(rng.uniform(0, 300, (10, 2)), rng.uniform(5, 20, 10))
    a = Planner(CFG, obs).step(fleet(pos, goals), 0.1)
    b = Planner(CFG, obs).step(fleet(pos, goals), 0.1)
    assert np.array_equal(a.v_cmd, b.v_cmd)
    assert np.array_equal(a.yielding, b.yielding)


def test_memory_follows_system_ids_when_vehicles_come_and_go() -> None:
    planner = Planner(CFG)
    f = fleet([[0.0, 0.0], [500.0, 0.0]], [[1000.0, 0.0], [500.0, 1000.0]])
    for _ in range(10):
        planner.step(f, 0.1)
    v_second = planner.step(f, 0.1).v_cmd[1].copy()
    # Vehicle 1 drops out; vehicle 2 keeps its memory (its command continues smoothly).
    only2 = FleetInput(ids=np.array([2]), pos=f.pos[1:], vel=f.vel[1:], goals=f.goals[1:],
                       travelled_m=np.zeros(1))
    out = planner.step(only2, 0.1)
    assert np.linalg.norm(out.v_cmd[0] - v_second) <= CFG.max_accel_mps2 * 0.1 + 1e-9


def test_non_finite_rows_get_zero_commands_and_do_not_poison_neighbours() -> None:
    pos = [[0.0, 0.0], [60.0, 0.0], [30.0, 30.0]]
    goals = [[0.0, 900.0], [60.0, -900.0], [900.0, 900.0]]
    clean = Planner(CFG).step(fleet(pos[:2], goals[:2], travelled_m=np.array([100.0, 300.0])), 0.1)
    bad = fleet(pos, goals, travelled_m=np.array([100.0, 300.0, 5.0]))
    p = bad.pos.copy()
    p[2, 0] = np.nan
    out = Planner(CFG).step(dataclasses.replace(bad, pos=p), 0.1)
    assert np.all(np.isfinite(out.v_cmd))
    assert np.all(out.v_cmd[2] == 0.0)
    assert np.array_equal(out.v_cmd[:2], clean.v_cmd)
    inf_goal = dataclasses.replace(bad, goals=np.where(np.arange(3)[:, None] == 0, np.inf, bad.goals))
    out2 = Planner(CFG).step(inf_goal, 0.1)
    assert np.all(np.isfinite(out2.v_cmd)) and np.all(out2.v_cmd[0] == 0.0)


# -- the stopping-distance safety filter -------------------------------------------------------


def _closing_pair(**cfg_kw: object) -> tuple[FleetInput, Planner]:
    # UAV 2 (the longer path: it does not yield) flies west at v_max straight at UAV 1,
    # which hovers 50 m ahead: the predicted closest approach is 5 s away (not tight yet),
    # and the gap beyond r_u, margin and one second of lag is 22 m: room sqrt(2 * 1.5 * 22)
    # = 8.1 m/s, below v_max.
    f = fleet([[0.0, 0.0], [50.0, 0.0]], [[0.0, 900.0], [-900.0, 0.0]],
              travelled_m=np.array([100.0, 300.0]),
              vel=np.array([[0.0, 0.0, 0.0], [-10.0, 0.0, 0.0]]))
    return f, Planner(dataclasses.replace(CFG, **cfg_kw))  # type: ignore[arg-type]


def test_safety_filter_holds_the_non_yielder_to_its_stopping_room() -> None:
    f, planner = _closing_pair()
    out = planner.step(f, 0.1)
    assert out.yielding.tolist() == [True, False]
    west = -out.v_cmd[1, 0]
    # It brakes at the acceleration limit towards the 8.1 m/s it may still close at.
    assert west == pytest.approx(10.0 - CFG.max_accel_mps2 * 0.1, abs=1e-6)
    f, planner = _closing_pair(safety_non_yielders=False)
    out = planner.step(f, 0.1)
    assert out.yielding.tolist() == [True, False]
    assert -out.v_cmd[1, 0] == pytest.approx(10.0, abs=1e-6)


def test_safety_filter_caps_the_speed_into_an_obstacle_by_its_stopping_distance() -> None:
    # Flying east at v_max towards a 20 m obstacle whose danger edge is 30 m ahead, goal beyond.
    obstacles = Obstacles(np.array([[50.0, 0.0]]), np.array([20.0]))
    f = fleet([[0.0, 0.0]], [[900.0, 0.0]], vel=np.array([[10.0, 0.0, 0.0]]))
    v = []
    for on in (True, False):
        planner = Planner(dataclasses.replace(CFG, safety_filter=on, escape_enabled=False),
                          obstacles)
        v.append(float(planner.step(f, 0.1).v_cmd[0, 0]))
    assert v[0] == pytest.approx(10.0 - CFG.max_accel_mps2 * 0.1, abs=1e-6)
    assert v[1] > v[0]


def test_safety_filter_slides_a_blocked_pair_past_each_other() -> None:
    # dense 159's deadlock (docs/benchmarks.md): UAV 2 settled on its goal at the origin and was
    # pushed 29 m east of it, between an obstacle and UAV 1, which still comes east and has
    # the right of way. Each resultant points a little into the other, 18 m away: capping the
    # speed along it stopped both for good. Trimming only the closing part slides them past.
    obs = Obstacles(np.array([[74.3, 23.7]]), np.array([19.3]))
    goals = [[282.5, -16.9], [0.0, 0.0]]
    result = []
    for sliding in (True, False):
        planner = Planner(dataclasses.replace(CFG, safety_slide=sliding), obs)
        planner.step(fleet([[-68.6, -1.2], [0.0, 0.0]], goals), 0.1)  # UAV 2 settles
        f = fleet([[11.4, -1.2], [28.4, 4.6]], goals, travelled_m=np.array([300.0, 500.0]))
        closest = np.inf
        for _ in range(600):
            out = planner.step(f, 0.1)
            f = dataclasses.replace(f, pos=f.pos + out.v_cmd * 0.1, vel=out.v_cmd)
            closest = min(closest, float(np.hypot(*(f.pos[0, :2] - f.pos[1, :2]))))
        result.append((np.hypot(*(f.pos[:, :2] - np.array(goals)).T), closest))
    (slid, closest_slid), (stuck, _) = result
    assert np.all(slid <= CFG.arrival_tolerance_m + 1e-6)
    assert closest_slid > CFG.danger_radius_m
    assert stuck[0] > 250.0 and stuck[1] > 25.0  # without the slide: the deadlock


def test_slide_under_several_allowances_trims_at_v_max_and_keeps_a_way_out() -> None:
    # crowded 18's lock (docs/tuning.md): a settled UAV pushed at 109 m/s away from the UAV it
    # gives way to (allowance 0: the first row), into neighbours with allowances 6.7-9.9 m/s.
    f = np.array([[-11.65, 108.92]])
    nrm = np.array([[-0.078, 0.997], [0.977, 0.212], [-0.968, 0.253], [-0.806, -0.591],
                    [-0.011, -1.0]])
    limit = (np.zeros(5, dtype=np.int64), nrm / np.hypot(nrm[:, 0], nrm[:, 1])[:, None],
             np.array([0.0, 8.466, 8.524, 9.948, 6.656]))

    def closing(g: np.ndarray) -> np.ndarray:
        out: np.ndarray = -(limit[1] @ g[0])  # m/s towards each hazard
        return out

    full = slide(f, limit, None)
    # At full size the two trims (north, north-east) sum to a resultant into the first row's
    # hazard: along that heading the filter allows no speed at all.
    assert closing(full)[0] > 1.0
    heading = full / np.hypot(*full[0])
    assert speed_cap(heading, limit)[0] == pytest.approx(0.0, abs=1e-9)
    scaled = slide(f, limit, CFG.max_speed_mps)
    # Trimmed at v_max it opens from the first and closes on none faster than allowed.
    assert closing(scaled)[0] <= 0.0
    assert np.all(closing(scaled) <= limit[2] + 1e-9)
    heading = scaled / np.hypot(*scaled[0])
    assert speed_cap(heading, limit)[0] > 5.0
    # One binding allowance: the part along the hazard is kept whole, as before.
    one = (limit[0][4:], limit[1][4:], limit[2][4:])
    assert slide(f, one, CFG.max_speed_mps)[0] == pytest.approx(slide(f, one, None)[0])
    assert slide(f, one, CFG.max_speed_mps)[0, 0] == pytest.approx(-11.65 - 0.011 * 102.3, abs=0.1)


def test_reused_neighbour_search_gives_the_setpoints_of_a_fresh_one() -> None:
    # 200 vehicles flying through 50 obstacles: one planner reuses its neighbour lists while
    # nobody has moved far, the other searches every tick; every output must match.
    rng = np.random.default_rng(3)
    n = 200
    pos = np.concatenate([rng.uniform(0.0, 1500.0, (n, 2)), np.full((n, 1), 20.0)], axis=1)
    ang = rng.uniform(0.0, 2.0 * np.pi, n)
    vel = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], axis=-1) * 9.0
    f = FleetInput(ids=np.arange(1, n + 1, dtype=np.int64), pos=pos, vel=vel,
                   goals=pos + vel * 60.0, travelled_m=rng.uniform(0.0, 500.0, n))
    obstacles = Obstacles(rng.uniform(0.0, 1500.0, (50, 2)), rng.uniform(5.0, 30.0, 50))
    reuse, fresh = Planner(CFG, obstacles), Planner(CFG, obstacles)
    searches = 0
    for _ in range(30):
        before = reuse._cand
        a = reuse.step(f, 0.1)
        searches += reuse._cand is not before
        fresh._cand = None
        b = fresh.step(f, 0.1)
        # The same pairs, summed in another order: equal to rounding.
        for name in ("v_cmd", "f_uav", "f_obstacle"):
            assert np.allclose(getattr(a, name), getattr(b, name), rtol=0.0, atol=1e-9), name
        for name in ("yielding", "escaping", "escape_target"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        f = dataclasses.replace(f, pos=f.pos + a.v_cmd * 0.1, vel=a.v_cmd)
    assert 1 < searches < 30  # the lists were reused, and renewed as the fleet moved


def test_a_fleet_moving_together_keeps_its_neighbour_lists_and_its_setpoints() -> None:
    # 100 vehicles in transit at 8 m/s east, each with its own small wander: their pairs
    # barely change, so after the first search the lists serve for the whole minute (no
    # obstacles: absolute motion does not matter); outputs still match a fresh search.
    rng = np.random.default_rng(5)
    n = 100
    pos = np.concatenate([rng.uniform(0.0, 600.0, (n, 2)), np.full((n, 1), 20.0)], axis=1)
    vel = np.concatenate([np.full((n, 1), 8.0), np.zeros((n, 2))], axis=1)
    vel[:, :2] += rng.normal(0.0, 0.05, (n, 2))
    f = FleetInput(ids=np.arange(1, n + 1, dtype=np.int64), pos=pos, vel=vel,
                   goals=pos + np.array([5000.0, 0.0, 0.0]), travelled_m=rng.uniform(0.0, 500.0, n))
    reuse, fresh = Planner(CFG), Planner(CFG)
    searches = 0
    for _ in range(600):  # one minute at 10 Hz: 480 m flown, far beyond the 10 m skin
        before = reuse._cand
        a = reuse.step(f, 0.1)
        searches += reuse._cand is not before
        fresh._cand = None
        b = fresh.step(f, 0.1)
        assert np.allclose(a.v_cmd, b.v_cmd, rtol=0.0, atol=1e-9)
        assert np.array_equal(a.yielding, b.yielding)
        f = dataclasses.replace(f, pos=f.pos + f.vel * 0.1)  # the fleet flies its own velocities
    assert searches <= 3


def test_a_vehicle_at_its_goal_at_speed_arrives_only_where_it_can_stop_there() -> None:
    # Its rest point: the velocity loop's lag, then braking at the acceleration limit.
    tol, a, lag = CFG.arrival_tolerance_m, CFG.max_accel_mps2, CFG.safety_lag_s

    def arrived(y: float, vy: float) -> bool:
        out = Planner(CFG).step(fleet([[0.0, y]], [[0.0, 150.0]],
                                      vel=np.array([[0.0, vy, 0.0]])), 0.1)
        return bool(out.arrived[0])

    # 1.6 m short at 4.5 m/s (a restart mid-cruise): at rest 6.3 m past the goal, not arrived.
    assert 4.5 * lag + 4.5**2 / (2 * a) - 1.6 > tol and not arrived(148.4, 4.5)
    # Coming in slowly, as the attraction brings it (k_a d): arrived where it is.
    assert arrived(148.4, 0.4)
    # 1.9 m past and still moving away at 1.5 m/s: at rest 3.8 m past, not arrived.
    assert 1.9 + 1.5 * lag + 1.5**2 / (2 * a) > tol and not arrived(151.9, 1.5)
    # Standing 1.9 m off: arrived.
    assert arrived(151.9, 0.0)


def test_with_a_settling_band_a_pair_near_its_goals_repels_within_it_not_within_s() -> None:
    """80 m apart: outside r_u + t (65 m), inside r_u + s (115 m)."""

    def push(goal_north_1: float, cfg: PlannerConfig) -> float:
        f = fleet([[0.0, 0.0], [80.0, 0.0]], [[0.0, goal_north_1], [80.0, 300.0]],
                  travelled_m=np.array([0.0, 50.0]))  # UAV 1 yields (Algorithm 1)
        return float(np.abs(Planner(cfg).step(f, 0.1).f_uav).max())

    assert CFG.settling_band_m == 0.0  # opt-in (docs/tuning.md)
    on = dataclasses.replace(CFG, settling_band_m=CFG.obstacle_warning_band_m)
    # UAV 1 within 2 r_g of its goal: the pair is settling, and 80 m is outside its ring.
    assert push(60.0, on) == 0.0
    assert push(60.0, CFG) > 0.0  # off: the band s everywhere, pushed
    # Both in transit (goals 300 m on): the band s, as before.
    assert push(300.0, on) > 0.0
    # Inside r_u + t the settling pair is pushed too.
    near = fleet([[0.0, 0.0], [50.0, 0.0]], [[0.0, 60.0], [50.0, 300.0]],
                 travelled_m=np.array([0.0, 50.0]))
    assert float(np.abs(Planner(on).step(near, 0.1).f_uav).max()) > 0.0
