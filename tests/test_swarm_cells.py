"""Spatial sharding, pure: cells, the subscription view with hysteresis, cell topics, the config
check of cell_size_m, the ACL and bridge texts."""

from __future__ import annotations

import random
import time

import numpy as np
import pytest

from companion.apf.data import FleetInput
from companion.config import GeoPoint, PlannerConfig, SwarmConfig, min_cell_size_m, parse_config
from companion.errors import ConfigErrors
from companion.swarm.acl import acl_text
from companion.swarm.bridge import Edge, Remote, bridge_acl, bridge_conf, edge_for
from companion.swarm.cells import CELL_HYSTERESIS_M, CellGrid, CellView, view_m
from companion.swarm.codec import PayloadRejected, Topics, VehicleState, encode_state
from companion.swarm.node import SwarmNode
from companion.swarm.security import BrokerSettings, Credentials

T = Topics("companion", "alpha")
G = CellGrid(200.0)


def test_cells_are_floor_of_the_enu_position() -> None:
    assert G.cell(0.0, 0.0) == (0, 0)
    assert G.cell(199.999, 0.0) == (0, 0)
    assert G.cell(200.0, -0.001) == (1, -1)  # on an edge: the cell east / north of it
    assert G.cell(-200.0, -200.1) == (-1, -2)


def test_square_meets_every_cell_it_touches() -> None:
    assert G.cells_in_square(100.0, 100.0, 50.0) == {(0, 0)}
    assert G.cells_in_square(0.0, 0.0, 175.0) == {(-1, -1), (-1, 0), (0, -1), (0, 0)}
    assert len(G.cells_in_square(100.0, 100.0, 175.0)) == 9
    assert G.distance_m(250.0, 100.0, (0, 0)) == pytest.approx(50.0)
    assert G.distance_m(250.0, 250.0, (0, 0)) == pytest.approx(50.0 * 2**0.5)
    assert G.distance_m(10.0, 10.0, (0, 0)) == 0.0


def test_defaults_view_and_minimum_cell() -> None:
    p, s = PlannerConfig(), SwarmConfig()
    assert view_m(p, s) == pytest.approx(15.0 + 100.0 + 2 * 10.0 * 3.0)  # the brake's "near"
    assert min_cell_size_m(p, s) == pytest.approx(15.0 + 100.0 + 2 * 10.0 * 2.0)
    assert s.cell_size_m >= min_cell_size_m(p, s) and not s.cells


def cols(cells: frozenset[tuple[int, int]]) -> list[int]:
    return sorted({c[0] for c in cells})


def test_view_subscribes_new_cells_before_dropping_old_with_hysteresis() -> None:
    v = CellView(G, 175.0)
    ch = v.plan([(100.0, 100.0)])
    assert ch.add == frozenset(G.cells_in_square(100.0, 100.0, 175.0)) and not ch.remove
    v.added(ch.add)
    assert not v.plan([(100.0, 100.0)])
    # Moving east: column -1 is no longer needed past 175 m but kept until 200 m (hysteresis).
    assert not v.plan([(180.0, 100.0)])
    ch = v.plan([(201.0, 100.0)])
    assert not ch.add and cols(ch.remove) == [-1]
    v.removed(ch.remove)
    # Column 2 is needed as soon as the square reaches it (x + 175 >= 400).
    assert not v.plan([(224.0, 100.0)])
    ch = v.plan([(226.0, 100.0)])
    assert cols(ch.add) == [2] and not ch.remove
    v.added(ch.add)
    # Back and forth across the cell edge at 200 m changes nothing once settled.
    ch = v.plan([(199.0, 100.0)])
    assert cols(ch.remove) == [2]  # 27 m back: past the band
    v.removed(ch.remove)
    for e in (201.0, 199.0, 201.0, 199.0, 201.0):
        assert not v.plan([(e, 100.0)]), e


def test_a_neighbour_in_range_is_always_in_a_subscribed_cell() -> None:
    """Random walks of one companion: after every change (add applied first) every point
    within the view of its current position is in an acknowledged cell."""
    rng = random.Random(7)
    v = CellView(G, 175.0)
    e = n = 0.0
    for _ in range(3000):
        e += rng.uniform(-15.0, 15.0)
        n += rng.uniform(-15.0, 15.0)
        ch = v.plan([(e, n)])
        v.added(ch.add)
        for _ in range(20):  # sample points of the view square
            q = (e + rng.uniform(-175.0, 175.0), n + rng.uniform(-175.0, 175.0))
            assert G.cell(*q) in v.active
        v.removed(ch.remove)
        assert G.cells_in_square(e, n, 175.0) <= v.active
        assert len(v.active) <= 16


def test_covers_with_margin_near_the_edge_of_the_view() -> None:
    v = CellView(G, 175.0)
    v.added({(0, 0)})
    assert v.covers(100.0, 100.0) and v.covers(100.0, 100.0, 50.0)
    assert not v.covers(190.0, 100.0, 20.0)  # (1, 0) is not heard, 10 m away
    assert v.covers(190.0, 100.0, 5.0)
    assert not v.covers(300.0, 100.0)
    v.reset()
    assert not v.active and v.changes == 1


def test_multiple_own_vehicles_union() -> None:
    v = CellView(G, 50.0)
    ch = v.plan([(100.0, 100.0), (900.0, 100.0)])
    assert ch.add == {(0, 0), (4, 0)}


def test_cell_topics_round_trip_and_refusals() -> None:
    assert T.cell_state((-3, 12), 7) == "companion/alpha/cell/-3/12/7/state"
    assert T.parse("companion/alpha/cell/-3/12/7/state") == (7, "state")
    assert T.parse_cell("companion/alpha/cell/0/-1/255/state") == ((0, -1), 255)
    assert T.cell_states((1, 2)) == "companion/alpha/cell/1/2/+/state"
    for bad in ("companion/alpha/cell/-0/1/7/state", "companion/alpha/cell/01/1/7/state",
                "companion/alpha/cell/1/1/007/state", "companion/alpha/cell/1/1/256/state",
                "companion/alpha/cell/1/1/7/status", "companion/alpha/cell/1/7/state",
                "companion/alpha/cell/+1/1/7/state", "companion/alpha/cell/1/1/7/state/x",
                "companion/alpha/cell/2000000/1/7/state", "companion/beta/cell/1/1/7/state"):
        with pytest.raises(PayloadRejected) as ei:
            T.parse(bad)
        assert ei.value.reason == "bad_topic", bad


HEAD = """
[origin]
lat_deg = -35.36
lon_deg = 149.16
alt_m = 584.0
[[vehicle]]
system_id = 1
link = "udpin:127.0.0.1:14550"
goal = { east_m = 100.0, north_m = 0.0, up_m = 10.0 }
[swarm]
enabled = true
"""


def test_config_cells_off_by_default_and_a_small_cell_is_refused_with_the_minimum() -> None:
    cfg = parse_config(HEAD, "a.toml")
    assert not cfg.swarm.cells and cfg.swarm.cell_size_m == 200.0
    cfg = parse_config(HEAD + "cells = true\ncell_size_m = 155.0\n", "a.toml")
    assert cfg.swarm.cells and cfg.swarm.cell_size_m == 155.0
    with pytest.raises(ConfigErrors) as ei:
        parse_config(HEAD + "cells = true\ncell_size_m = 120.0\n", "a.toml")
    (e,) = ei.value.errors
    assert e.key == "swarm.cell_size_m" and e.line == 13, e
    assert "120 m is smaller than" in str(e) and "(155 m =" in str(e)
    # Faster aircraft need bigger cells: the default is checked too.
    with pytest.raises(ConfigErrors) as ei:
        parse_config(HEAD.replace("[swarm]", "[planner]\nmax_speed_mps = 25.0\n[swarm]")
                     + "cells = true\n", "a.toml")
    assert "(215 m =" in str(ei.value)
    with pytest.raises(ConfigErrors) as ei:
        parse_config(HEAD + "cell_size_m = -5.0\n", "a.toml")
    assert "swarm.cell_size_m" in str(ei.value)


def test_acl_lets_a_vehicle_write_its_own_state_in_any_cell_only() -> None:
    text = acl_text(T, {"vehicle7": [7], "ground": []})
    block = text.split("user vehicle7\n")[1].split("\n\n")[0].splitlines()
    assert "topic write companion/alpha/cell/+/+/7/state" in block
    assert "topic read companion/alpha/cell/+/+/+/state" in block
    assert [ln for ln in block if ln.startswith("topic write")] == [
        "topic write companion/alpha/vehicle/7/state", "topic write companion/alpha/cell/+/+/7/state",
        "topic write companion/alpha/vehicle/7/status", "topic write companion/alpha/vehicle/7/result"]
    ground = text.split("user ground\n")[1].splitlines()
    assert not [ln for ln in ground if "write" in ln]


def test_bridge_forwards_only_the_cells_along_the_edge() -> None:
    edge = edge_for(PlannerConfig(), SwarmConfig(cells=True), "east", 0.0)
    assert edge.depth_m == pytest.approx(175.0 + CELL_HYSTERESIS_M)
    assert list(edge.cells("low")) == [-1] and list(edge.cells("high")) == [0]
    deep = Edge("north", 400.0, 150.0 * 2 + 100.0, 450.0)  # 400 m cells, 450 m deep: 2 rows
    assert list(deep.cells("low")) == [-1, 0] and list(deep.cells("high")) == [1, 2]
    with pytest.raises(ValueError, match="not on a cell boundary"):
        Edge("east", 150.0, 200.0, 200.0)
    conf = bridge_conf(T, edge, "low", Remote("10.0.0.2", 8883, "/etc/ca.crt", "bridge-w", "pw",
                                             "bridge-west"))
    lines = conf.splitlines()
    assert [ln for ln in lines if "/cell/" in ln] == [
        "topic companion/alpha/cell/-1/+/+/state both 0", "topic companion/alpha/cell/0/+/+/state both 0"]
    assert "address 10.0.0.2:8883" in lines and "bridge_insecure false" in lines
    assert "topic companion/alpha/vehicle/+/status both 1" in lines
    acl = bridge_acl(T, edge, "low", "bridge-w").splitlines()
    assert [ln for ln in acl if "/cell/" in ln] == [
        "topic readwrite companion/alpha/cell/-1/+/+/state",
        "topic readwrite companion/alpha/cell/0/+/+/state"]
    assert list(deep.band()) == [-1, 0, 1, 2]
    with pytest.raises(ValueError):
        bridge_conf(T, edge, "low", Remote("h", 1, "ca", "u", "has space", "n"))


# -- the node: who is forgotten when (in memory, no broker) -----------------------------------

NODE_CFG = HEAD.replace("[swarm]\nenabled = true\n", """[swarm]
enabled = true
ca_file = "/nonexistent/ca.crt"
state_stale_s = 2.0
brake_after_s = 3.0
cells = true
""")


def node_at() -> SwarmNode:
    cfg = parse_config(NODE_CFG, "n.toml")
    return SwarmNode(cfg, BrokerSettings("127.0.0.1", 1, Credentials("vehicle1", "pw"), None))


def hear(node: SwarmNode, sysid: int, east: float, north: float, age_s: float, now: float,
         seq: int) -> None:
    frame = node.frame
    lat, lon, alt = frame.to_geodetic(np.array([east, north, 10.0]))
    s = VehicleState(sysid, round((now - age_s) * 1000), seq, float(lat), float(lon), float(alt),
                     (0.0, 0.0, 0.0), 5.0, GeoPoint(float(lat), float(lon), float(alt)), "flying")
    cell = node.cells.grid.cell(east, north) if node.cells else (0, 0)
    node._on_message(node.topics.cell_state(cell, sysid), encode_state(s), now - age_s)


def own_at(east: float, north: float) -> FleetInput:
    return FleetInput(np.array([1]), np.array([[east, north, 10.0]]), np.zeros((1, 3)),
                      np.array([[0.0, 0.0, 10.0]]), np.zeros(1), np.array([True]), np.zeros(1))


def test_node_forgets_who_left_the_cells_heard_never_a_lost_neighbour_nearby() -> None:
    node = node_at()
    assert node.cells is not None
    now = time.time()
    node.client.follow([(100.0, 100.0)])
    node.cells.added(node.cells.plan([(100.0, 100.0)]).add)  # as if the broker acknowledged
    hear(node, 2, 150.0, 120.0, 0.0, now, 1)  # 50 m away
    hear(node, 3, 260.0, 100.0, 0.0, now, 1)  # 160 m away, fresh
    hear(node, 4, 370.0, 100.0, 5.0, now, 1)  # stale, 30 m from the unheard column 2 (x >= 400)
    hear(node, 5, 390.0, 100.0, 5.0, now, 1)  # stale, 10 m from column 2: may have flown into it
    hear(node, 6, 120.0, 90.0, 5.0, now, 1)  # stale (lost?) right next to us
    node.plan_input(own_at(100.0, 100.0), now)
    assert sorted(k for k, _, _ in node.table.positions()) == [2, 3, 4, 6]
    assert node.forgotten == 1
    # Our aircraft moves 400 m east: columns -1 and 0 are dropped once the new ones are up.
    node.client.follow([(500.0, 100.0)])
    ch = node.cells.plan([(500.0, 100.0)])
    node.plan_input(own_at(500.0, 100.0), now)  # the new cells are not acknowledged yet:
    assert len(node.table) == 4  # nobody is judged on an incomplete view
    node.cells.added(ch.add)
    node.cells.removed(ch.remove)
    node.plan_input(own_at(500.0, 100.0), now)
    # 3 and the stale 4 lie in column 1, still heard, far from any unheard cell: kept.
    assert sorted(k for k, _, _ in node.table.positions()) == [3, 4]
    assert "cells (" in node.status_line()


def test_node_keeps_everyone_while_the_broker_is_away() -> None:
    node = node_at()
    assert node.cells is not None
    now = time.time()
    node.cells.added(node.cells.plan([(100.0, 100.0)]).add)
    hear(node, 2, 150.0, 120.0, 0.0, now, 1)
    node.cells.reset()  # connection lost: no subscription in the new session yet
    for dt in (1.0, 5.0, 10.0):
        node.plan_input(own_at(100.0, 100.0), now + dt)
    assert len(node.table) == 1  # still there: it repels, grows, and the brake can see it
    inp, brake = node.plan_input(own_at(100.0, 100.0), now + 10.0)
    assert brake[0] and inp.extra_radius_m is not None and inp.extra_radius_m[1] > 0.0


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_node_with_no_position_yet_neither_follows_nor_publishes() -> None:
    node = node_at()
    assert node.cells is not None
    nan = np.full((1, 3), np.nan)
    node.plan_input(own_at(float("nan"), float("nan")), time.time())  # no crash, no cells
    assert not node.cells.plan([]).add and not node.cells.active
    assert node.publish([1], nan, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), ["flying"],
                        np.zeros(1)) == 0
    inf = np.array([[np.inf, 0.0, 10.0]])
    assert node.publish([1], inf, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), ["flying"],
                        np.zeros(1)) == 0
