"""Routes: config keys and their checks, mission items to waypoints and fences, leg progress."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import mavlink as mc
from companion.config import Point, RoutePoint, parse_config, parse_route_points
from companion.errors import ConfigErrors
from companion.geodesy import EnuFrame
from companion.mission.items import fence_geometry, mission_plan
from companion.mission.route import LegState, RouteTable, resolve_route
from tests.configs import ORIGIN

HEAD = """
[origin]
lat_deg = -35.363261
lon_deg = 149.16523
alt_m = 584.0

[[obstacle]]
center = { east_m = 100.0, north_m = 0.0 }
danger_radius_m = 20.0

[fence]
center = { east_m = 0.0, north_m = 0.0 }
radius_m = 500.0
"""


def one_error(text: str) -> str:
    with pytest.raises(ConfigErrors) as ei:
        parse_config(text, "c.toml")
    (e,) = ei.value.errors
    return e.one_line()


def test_a_route_replaces_the_goal_and_its_last_point_is_the_goal() -> None:
    cfg = parse_config(HEAD + """
[[vehicle]]
system_id = 1
route = [{ east_m = 50.0, north_m = 50.0, up_m = 20.0, hold_s = 5.0 },
         { east_m = 200.0, north_m = 60.0, up_m = 20.0, speed_mps = 4.0, acceptance_m = 3.0 }]
""", "c.toml")
    v = cfg.vehicles[0]
    assert v.goal.enu == (200.0, 60.0, 20.0) and len(v.route) == 2
    assert v.route[0].hold_s == 5.0 and math.isnan(v.route[0].speed_mps)
    assert (v.route[1].speed_mps, v.route[1].acceptance_m) == (4.0, 3.0)
    assert v.route_points() == v.route


@pytest.mark.parametrize(("point", "why"), [
    ("{ east_m = 100.0, north_m = 5.0 }", "vehicle[0].route[1]: inside obstacle[0]"),
    ("{ east_m = 900.0, north_m = 5.0 }", "vehicle[0].route[1]: outside the fence"),
    ("{ east_m = 9.0, north_m = 5.0, hold_s = -1.0 }",
     "vehicle[0].route[1].hold_s: expected a value >= 0, got -1"),
])
def test_a_bad_route_point_is_one_line_with_key_and_line(point: str, why: str) -> None:
    text = HEAD + f"""
[[vehicle]]
system_id = 1
route = [{{ east_m = 50.0, north_m = 50.0 }},
         {point}]
"""
    line = next(k for k, ln in enumerate(text.splitlines(), start=1) if ln.startswith("route"))
    assert one_error(text) == f"c.toml:{line}: {why}"


def test_goal_and_route_together_or_neither_are_refused() -> None:
    both = HEAD + """
[[vehicle]]
system_id = 1
goal = { east_m = 1.0, north_m = 1.0 }
route = [{ east_m = 50.0, north_m = 50.0 }]
"""
    assert "give either goal or route" in one_error(both)
    assert "goal: is required" in one_error(HEAD + "\n[[vehicle]]\nsystem_id = 1\n")
    cfg = parse_config(HEAD + '\n[[vehicle]]\nsystem_id = 1\nmission = "autopilot"\n', "c.toml")
    assert not cfg.vehicles[0].goal_given


def test_fence_from_the_autopilot() -> None:
    cfg = parse_config('fence = "autopilot"\n[[vehicle]]\nsystem_id = 1\n'
                       'goal = { east_m = 1.0, north_m = 1.0 }\n', "c.toml")
    assert cfg.geometry.fence_source == "autopilot" and cfg.geometry.fence is None
    cfg = parse_config('[fence]\nsource = "autopilot"\n[[vehicle]]\nsystem_id = 1\n'
                       'goal = { east_m = 1.0, north_m = 1.0 }\n', "c.toml")
    assert cfg.geometry.fence_source == "autopilot"


def test_route_points_of_a_command_are_checked_the_same_way() -> None:
    (p,) = parse_route_points([{"east_m": 1.0, "north_m": 2.0, "up_m": 3.0}])
    assert p.point.enu == (1.0, 2.0, 3.0)
    for bad in ([], "x", [{"east_m": 1.0}], [{"east_m": 1.0, "north_m": "a"}]):
        with pytest.raises(ConfigErrors):
            parse_route_points(bad)


def item(seq: int, command: int, p1: float = 0.0, p2: float = 0.0, lat: float = -35.36,
         lon: float = 149.16, z: float = 20.0, frame: int = 6) -> mc.MissionItem:
    return mc.MissionItem(1, 1, 250, seq, frame, command, (p1, p2, 0.0, 0.0), lat, lon, z, 0)


def test_mission_items_become_waypoints_and_the_rest_is_reported() -> None:
    items = [item(0, 16, z=584.0, frame=0), item(1, 22), item(2, 16, 5.0, 3.0),
             item(3, 178, 1.0, 4.0), item(4, 19, 7.0, lat=0.0, lon=0.0), item(5, 183),
             item(6, 16, lat=-35.37), item(7, 21, lat=0.0, lon=0.0), item(8, 16)]
    mp = mission_plan(items, home_amsl_m=584.0, auto_takeoff=False, home_item=True)
    assert [(p.seq, p.hold_s, p.acceptance_m if not math.isnan(p.acceptance_m) else None,
             p.speed_mps if not math.isnan(p.speed_mps) else None, p.action)
            for p in mp.points] == [(2, 12.0, 3.0, None, "waypoint"),
                                    (6, 0.0, None, 4.0, "waypoint"), (7, 0.0, None, 4.0, "land")]
    assert mp.points[0].point.geo is not None and mp.points[0].point.geo.alt_m == 604.0
    assert [(u.seq, u.command) for u in mp.unflyable] == [(1, 22), (5, 183)]
    with_takeoff = mission_plan(items, home_amsl_m=584.0, auto_takeoff=True, home_item=True)
    assert [(u.seq, u.command) for u in with_takeoff.unflyable] == [(5, 183)]
    no_home = mission_plan(items[2:3], home_amsl_m=math.nan, auto_takeoff=False, home_item=False)
    assert no_home.points == () and "home is not known" in no_home.unflyable[0].why


def test_fence_items_become_zones() -> None:
    sq = [(-35.36, 149.16), (-35.36, 149.17), (-35.37, 149.17), (-35.37, 149.16)]
    items = [item(k, 5001, 4.0, lat=a, lon=b, z=0.0) for k, (a, b) in enumerate(sq)]
    items += [item(4, 5004, 30.0), item(5, 5000), item(6, 5003, 100.0), item(7, 5002, 3.0)]
    g, bad = fence_geometry(items)
    assert g.fence is not None and len(g.fence.polygon) == 4
    assert len(g.exclusions) == 1 and g.exclusions[0].radius_m == 30.0
    assert [(u.seq, u.command) for u in bad] == [(6, 5003), (7, 5002)]


def test_the_route_table_walks_the_legs_with_holds_and_pauses() -> None:
    frame = EnuFrame(ORIGIN)
    goals = np.zeros((1, 3))
    t = RouteTable(goals)
    pts = (RoutePoint(pt(10, 0), hold_s=2.0), RoutePoint(pt(20, 0), speed_mps=3.0),
           RoutePoint(pt(30, 0), acceptance_m=5.0))
    t.assign(0, resolve_route(pts, frame, 2.0, "config"), 0.0)
    s = np.array([0])
    assert goals[0].tolist() == [10.0, 0.0, 0.0] and t.leg_text(0) == "1/3"
    t.step(s, np.array([[7.0, 0.0, 0.0]]), 1.0)  # 3 m out: not yet
    assert LegState(list(LegState)[t.state[0]]) is LegState.FLYING
    t.step(s, np.array([[8.5, 0.0, 0.0]]), 2.0)  # reached: hold 2 s
    assert t.notes[-1].event == "hold" and goals[0, 0] == 10.0
    t.step(s, np.array([[9.0, 0.0, 0.0]]), 3.9)
    assert t.leg_text(0) == "1/3"
    t.step(s, np.array([[9.0, 0.0, 0.0]]), 4.0)
    assert t.leg_text(0) == "2/3" and goals[0, 0] == 20.0 and t.speed_mps[0] == 3.0
    t.pause(0, np.array([12.0, 1.0, 20.0]), 5.0)
    assert t.paused(0) and goals[0].tolist() == [12.0, 1.0, 20.0] and not t.done(s)[0]
    t.step(s, np.array([[20.0, 0.0, 0.0]]), 6.0)  # paused: no progress even at the point
    assert t.leg_text(0) == "2/3"
    assert t.resume(0, 7.0) and goals[0, 0] == 20.0 and not t.resume(0, 7.0)
    t.step(s, np.array([[19.0, 0.0, 0.0]]), 8.0)
    # The last point without a hold or an action: arrival is the planner's, as for a goal.
    assert t.leg_text(0) == "3/3" and t.done(s)[0] and not t.watch[0]
    hold_last = (RoutePoint(pt(10, 0)), RoutePoint(pt(20, 0), hold_s=1.0, action="land"))
    t.assign(0, resolve_route(hold_last, frame, 2.0, "goto"), 10.0)
    t.step(s, np.array([[10.0, 0.0, 0.0]]), 10.0)
    assert not t.done(s)[0]
    t.step(s, np.array([[19.0, 0.0, 0.0]]), 11.0)
    t.step(s, np.array([[19.0, 0.0, 0.0]]), 12.0)
    assert t.done(s)[0] and t.notes[-1].event == "route_done" and t.action(0) == "land"


def pt(e: float, n: float) -> Point:
    return Point(enu=(float(e), float(n), 0.0))


def test_simulate_flies_a_config_route_in_order_with_the_hold_and_the_speed() -> None:
    from companion.simulate import config_legs, run_simulation

    cfg = parse_config("""
[[vehicle]]
system_id = 1
start = { east_m = 0.0, north_m = 0.0, up_m = 20.0 }
route = [{ east_m = 100.0, north_m = 0.0, up_m = 20.0, hold_s = 4.0 },
         { east_m = 100.0, north_m = 100.0, up_m = 20.0, speed_mps = 4.0 },
         { east_m = 0.0, north_m = 100.0, up_m = 20.0 }]
""", "r.toml")
    res = run_simulation(cfg)
    assert res.report["system"]["all_reached"]
    p, t = res.tracks.pos[:, 0, :2], res.tracks.t
    d = [np.hypot(p[:, 0] - e, p[:, 1] - n) for e, n in ((100, 0), (100, 100), (0, 100))]
    first = [int(np.flatnonzero(di <= 2.0)[0]) for di in d]
    assert first[0] < first[1] < first[2]
    near = d[0][first[0]:] <= 4.0
    left = first[0] + int(np.argmin(near))
    assert t[left] - t[first[0]] >= 4.0  # held there
    leg2 = slice(left, first[1])
    step = np.hypot(*np.diff(p[leg2], axis=0).T) / np.diff(t[leg2])
    assert step.max() <= 4.0 + 0.05  # the speed of the leg to the second point
    leg3 = slice(first[1], first[2])
    assert (np.hypot(*np.diff(p[leg3], axis=0).T) / np.diff(t[leg3])).max() > 6.0
    assert list(config_legs(cfg)) == [1] and config_legs(cfg)[1][0].shape == (3, 3)
