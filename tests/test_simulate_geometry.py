"""Polygons, the fence, the global guide and crowded goals, flown by `companion simulate`."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks.scenarios import crowded, crowded_grid, pocket, row_swap
from companion.config import PlannerConfig, load_config
from companion.flightlog import read_flight_log
from companion.geometry.shapes import Fence, Shapes
from companion.planner import FleetInput, Obstacles, Planner
from companion.plot import routes_from_log
from companion.scenario import shapes_from_meta
from companion.simulate import run_simulation, simulate_scenario

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "config" / "scenarios"
GEOMETRY_SCENARIOS = ("u-pocket.toml", "polygon-block.toml", "fenced-field.toml")


@cache
def report(name: str, variant: str = "default") -> dict[str, Any]:
    return run_simulation(load_config(SCEN / name), variant=variant).report


@pytest.mark.parametrize("name", GEOMETRY_SCENARIOS)
def test_geometry_scenarios_all_reach_without_danger_entries(name: str) -> None:
    rep = report(name)
    assert rep["system"]["all_reached"], rep["vehicles"]
    assert rep["system"]["danger_entries"] == 0, rep["system"]
    assert rep["system"]["min_obstacle_clearance_m"] > 0.0


def test_u_pocket_traps_plain_apf_and_the_guide_gets_out() -> None:
    plain = report("u-pocket.toml", "no-guide")
    assert not plain["system"]["all_reached"]  # the local minimum: stuck in the pocket
    assert plain["system"]["danger_entries"] == 0
    guided = report("u-pocket.toml")
    assert guided["system"]["all_reached"]


def test_fig4_with_the_guide_goes_round_without_algorithm2() -> None:
    cfg = load_config(SCEN / "fig4-local-minimum.toml")
    guided = run_simulation(cfg, planner_cfg=dataclasses.replace(cfg.planner, global_guide=True))
    alone = report("fig4-local-minimum.toml")
    assert guided.report["system"]["all_reached"] and guided.report["system"]["danger_entries"] == 0
    assert guided.report["escaped"] == []  # the route goes round: no local minimum to escape
    assert alone["escaped"] == [1]
    assert guided.report["system"]["path_length_m"] < alone["system"]["path_length_m"]


def test_log_has_routes_and_shapes_and_plot_draws_them(tmp_path: Path) -> None:
    log, png, png2 = tmp_path / "f.jsonl", tmp_path / "f.png", tmp_path / "g.png"
    p = subprocess.run([sys.executable, "-m", "companion", "simulate", str(SCEN / "fenced-field.toml"),
                        "--json", "--log", str(log), "--plot", str(png)],
                       capture_output=True, text=True, check=False)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["system"]["danger_entries"] == 0
    records = list(read_flight_log(log))
    shapes = shapes_from_meta(records[0])
    assert shapes.fence is not None and shapes.fence.vertices is not None
    assert len(shapes.polygons) == 1
    routes = routes_from_log(log)
    assert routes, "no route record"
    for pts in routes.values():
        assert pts.shape[1] == 2 and pts.shape[0] >= 2
    goals = {v["sysid"]: v["goal"][:2] for v in records[0]["vehicles"]}
    for vid, pts in routes.items():
        np.testing.assert_allclose(pts[-1], goals[vid], atol=1e-3)
    q = subprocess.run([sys.executable, "-m", "companion", "plot", str(log), "-o", str(png2)],
                       capture_output=True, text=True, check=False)
    assert q.returncode == 0, q.stderr
    assert png.stat().st_size > 10_000 and png2.stat().st_size > 10_000


@pytest.mark.parametrize("seed", range(6))
def test_crowded_goal_grid_40_m_all_settle(seed: int) -> None:
    # Every grid at the hardest spacing: goals 40 m apart, r_u = 15 m.
    sc = crowded_grid(seed, 40.0)
    rep = simulate_scenario(sc, PlannerConfig(), 240.0, 0.05).report
    assert rep["system"]["danger_entries"] == 0, rep["system"]
    assert rep["system"]["all_reached"], [v["id"] for v in rep["vehicles"] if not v["reached_goal"]]


def test_row_swap_between_held_goals_passes_instead_of_bouncing() -> None:
    # Two UAVs swapping goals 40 m apart along a row, settled UAVs 40 m to either side:
    # near the goals the pair is tight only within r_u + 5 m and gives way by a velocity
    # change, so they pass each other; with the transit rules (both pushed apart along the
    # row within the tight distance) one bounces round the other (docs/tuning.md).
    sc = row_swap()
    on = simulate_scenario(sc, PlannerConfig(), 200.0, 0.05).report
    off = simulate_scenario(sc, PlannerConfig(goal_give_way=False), 200.0, 0.05).report
    for rep in (on, off):
        assert rep["system"]["all_reached"], rep["vehicles"]
        assert rep["system"]["danger_entries"] == 0, rep["system"]

    def swappers(rep: dict[str, Any]) -> list[float]:
        return [v["path_length_m"] / v["straight_line_m"] for v in rep["vehicles"][6:]]

    def held_moved(rep: dict[str, Any]) -> float:
        return float(sum(v["path_length_m"] for v in rep["vehicles"][:6]))

    assert max(swappers(on)) < 1.10, swappers(on)
    assert on["system"]["duration_s"] < 75.0, on["system"]
    assert held_moved(on) < 200.0, on["vehicles"]
    # Without the rule: one swapper a third longer, and the swap 15 s or more later (the
    # held UAVs barely move either way: 9 m, the filter holds the pair 21 m apart).
    assert max(swappers(off)) > 1.25, swappers(off)
    assert off["system"]["duration_s"] > on["system"]["duration_s"] + 15.0, (off["system"],
                                                                          on["system"])


def test_crowded_without_right_of_way_leaves_some_circling() -> None:
    failures = 0
    for seed in range(4):
        _, sc = crowded(seed)
        rep = simulate_scenario(sc, PlannerConfig(settle_right_of_way=False), 240.0, 0.05).report
        failures += not rep["system"]["all_reached"]
    assert failures >= 2


@pytest.mark.parametrize("seed", [0, 1])
def test_pocket_family_guided_and_unguided(seed: int) -> None:
    _, sc = pocket(seed)
    guided = simulate_scenario(sc, PlannerConfig(), 240.0, 0.05).report
    plain = simulate_scenario(sc, PlannerConfig(global_guide=False), 240.0, 0.05).report
    assert guided["system"]["all_reached"] and guided["system"]["danger_entries"] == 0
    assert not plain["system"]["all_reached"]


def _fly(planner: Planner, pos: np.ndarray, goal: np.ndarray, ticks: int) -> np.ndarray:
    """One UAV flown by a point-mass integration of the commands; its track (T, 2)."""
    p, v = pos.astype(float).copy(), np.zeros(3)
    track = []
    for _ in range(ticks):
        out = planner.step(FleetInput(np.array([1]), p[None], v[None], goal[None], np.zeros(1)), 0.1)
        planner.update_guide()
        v = out.v_cmd[0]
        p = p + v * 0.1
        track.append(p[:2].copy())
    return np.array(track)


def test_a_goal_outside_the_fence_is_never_reached_by_leaving_it() -> None:
    fence = Fence(vertices=np.array([[0.0, -200.0], [300.0, -200.0], [300.0, 200.0], [0.0, 200.0]]))
    planner = Planner(PlannerConfig(), Obstacles.none(), Shapes(fence=fence))
    track = _fly(planner, np.array([50.0, 0.0, 20.0]), np.array([600.0, 0.0, 20.0]), 600)
    assert track[:, 0].max() < 300.0  # repelled from inside, held by the stopping distance
    assert track[:, 0].max() > 250.0  # it does fly towards the goal until the fence's band


def test_straight_at_a_polygon_wall_without_guide_never_enters() -> None:
    wall = np.array([[200.0, -150.0], [230.0, -150.0], [230.0, 150.0], [200.0, 150.0]])
    cfg = PlannerConfig(global_guide=False, escape_enabled=False)
    planner = Planner(cfg, Obstacles.none(), Shapes((wall,)))
    track = _fly(planner, np.array([0.0, 0.0, 20.0]), np.array([500.0, 0.0, 20.0]), 600)
    assert track[:, 0].max() < 200.0
    out = planner.step(FleetInput(np.array([1]), np.array([[170.0, 0.0, 20.0]]), np.zeros((1, 3)),
                                  np.array([[500.0, 0.0, 20.0]]), np.zeros(1)), 0.1)
    assert out.f_obstacle[0, 0] < 0.0  # the clearance form of [8]: away from the wall


def test_the_guide_is_planned_beside_the_tick_and_cached() -> None:
    _, sc = pocket(0)
    planner = Planner(PlannerConfig(), sc.obstacles, sc.shapes)
    fleet = FleetInput(sc.ids, sc.starts, np.zeros_like(sc.starts), sc.goals, np.zeros(sc.ids.size))
    planner.step(fleet, 0.1)
    assert planner.route_of(1) is None  # step alone never plans
    planned = planner.update_guide()
    assert sorted(v for v, _ in planned) == sorted(int(i) for i in sc.ids)
    route = planner.route_of(1)
    assert route is not None
    planner.step(fleet, 0.1)
    assert planner.update_guide() == []  # cached: nothing asked for, nothing planned
    assert planner.route_of(1) is not None
