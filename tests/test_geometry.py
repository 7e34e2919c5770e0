"""Polygons, the fence and the global guide: clearance signs, directions, routes (property tests)."""

from __future__ import annotations

import itertools
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.geometry.guide import Guide
from companion.geometry.shapes import (
    Fence,
    ShapeIndex,
    Shapes,
    circles_violation,
    fence_ring,
    polygon_problem,
    ring_ccw,
)

coord = st.floats(-300.0, 300.0, allow_nan=False)
size = st.floats(10.0, 120.0, allow_nan=False)


def rect(x0: float, y0: float, w: float, h: float) -> np.ndarray:
    """An axis-aligned rectangle's vertices (counter-clockwise)."""
    return np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]])


def rect_sdf(p: np.ndarray, x0: float, y0: float, w: float, h: float) -> np.ndarray:
    """Signed distance to the rectangle, positive outside (the closed form, for comparison)."""
    c = np.array([x0 + w / 2, y0 + h / 2])
    q = np.abs(p - c) - [w / 2, h / 2]
    outside = np.hypot(np.maximum(q[:, 0], 0.0), np.maximum(q[:, 1], 0.0))
    inside = np.minimum(np.maximum(q[:, 0], q[:, 1]), 0.0)
    out: np.ndarray = outside + inside
    return out


@settings(max_examples=60, deadline=None)
@given(coord, coord, size, size, st.lists(st.tuples(coord, coord), min_size=1, max_size=20))
def test_polygon_clearance_is_the_signed_distance(x0: float, y0: float, w: float, h: float,
                                                  pts: list[tuple[float, float]]) -> None:
    index = ShapeIndex(Shapes((rect(x0, y0, w, h),)))
    p = np.array(pts)
    c, unit = index.polygon_clearance(p, np.zeros(p.shape[0], dtype=np.int64))
    want = rect_sdf(p, x0, y0, w, h)
    np.testing.assert_allclose(c, want, atol=1e-6)
    clear = np.abs(want) > 1e-6  # a point on the boundary is neither side
    np.testing.assert_array_equal(index.violation(p)[clear], (want < 0.0)[clear])
    np.testing.assert_allclose(index.min_clearance(p), want, atol=1e-6)
    # The unit points towards more clearance: a small step along it increases it.
    away = rect_sdf(p + 0.5 * unit, x0, y0, w, h)
    far = np.abs(want) > 1.0
    assert (away[far] > want[far]).all()
    np.testing.assert_allclose(np.hypot(*unit.T), 1.0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.floats(50.0, 500.0), st.lists(st.tuples(coord, coord), min_size=1, max_size=20))
def test_circular_fence_clearance(radius: float, pts: list[tuple[float, float]]) -> None:
    index = ShapeIndex(Shapes(fence=Fence(center=np.zeros(2), radius_m=radius)))
    p = np.array(pts)
    c, unit = index.fence_clearance(p)
    want = radius - np.hypot(*p.T)
    # The circle is a fine inscribed polygon: at most r (1 - cos(pi / 128)) inside the circle.
    slack = radius * (1.0 - math.cos(math.pi / 128)) + 1e-6
    assert (c <= want + 1e-6).all() and (c >= want - slack).all()
    np.testing.assert_array_equal(index.violation(p)[np.abs(want) > slack],
                                  (want < 0)[np.abs(want) > slack])
    inward = -p / np.maximum(np.hypot(*p.T), 1e-9)[:, None]
    ok = (np.abs(want) > 1.0) & (np.hypot(*p.T) > 1.0)
    assert (np.einsum("ij,ij->i", unit[ok], inward[ok]) > 0.99).all()


def test_pairs_find_only_shapes_in_reach() -> None:
    index = ShapeIndex(Shapes((rect(0, 0, 10, 10), rect(100, 0, 10, 10)),
                              Fence(vertices=rect(-200, -200, 400, 400))))
    p = np.array([[5.0, 5.0], [30.0, 5.0], [60.0, 5.0], [190.0, 0.0]])
    rows, k = index.polygon_pairs(p, 25.0)
    assert sorted(zip(rows.tolist(), k.tolist(), strict=True)) == [(0, 0), (1, 0)]
    assert index.fence_rows(p, 25.0).tolist() == [3]


def test_polygon_problems() -> None:
    assert polygon_problem(np.array([[0, 0], [1, 0]])) == "a polygon needs at least 3 vertices, got 2"
    bow = np.array([[0, 0], [10, 10], [10, 0], [0, 10]])
    assert "Self-intersection" in (polygon_problem(bow) or "")
    assert polygon_problem(np.array([[0, 0], [1, 0], [2, 0]])) is not None
    assert polygon_problem(rect(0, 0, 5, 5)) is None
    closed = np.vstack([rect(0, 0, 5, 5), [[0, 0]]])
    assert polygon_problem(closed) is None


def test_rings_are_counter_clockwise() -> None:
    cw = rect(0, 0, 10, 5)[::-1]
    ccw = ring_ccw(cw)
    area2 = np.sum(ccw[:, 0] * np.roll(ccw[:, 1], -1) - np.roll(ccw[:, 0], -1) * ccw[:, 1])
    assert area2 > 0
    f = fence_ring(Fence(center=np.array([5.0, 5.0]), radius_m=100.0))
    np.testing.assert_allclose(np.hypot(*(f - 5.0).T), 100.0)
    assert circles_violation(np.array([[0.0, 0.0], [50.0, 0.0]]), np.zeros((1, 2)),
                             np.array([10.0])).tolist() == [True, False]


def _route_clearance(route: np.ndarray, start: np.ndarray, index: ShapeIndex,
                     centers: np.ndarray, radii: np.ndarray) -> float:
    """Smallest clearance along the polyline start -> route to every disk and polygon."""
    pts = np.vstack([start, route])
    s = np.linspace(0.0, 1.0, 200)[:, None]
    samples = np.concatenate([a + s * (b - a) for a, b in itertools.pairwise(pts)])
    c = index.min_clearance(samples) if index.n_polygons else np.full(samples.shape[0], np.inf)
    if radii.size:
        d = np.hypot(samples[:, None, 0] - centers[None, :, 0],
                     samples[:, None, 1] - centers[None, :, 1]) - radii
        c = np.minimum(c, d.min(axis=1))
    return float(c.min())


@settings(max_examples=25, deadline=None)
@given(st.floats(80.0, 160.0), st.floats(60.0, 120.0), st.floats(12.0, 25.0),
       st.floats(-math.pi, math.pi))
def test_guide_routes_out_of_a_pocket(width: float, depth: float, r: float, heading: float) -> None:
    """A U of overlapping disks opening towards the start: the route goes round, clear of it."""
    step = 1.5 * r
    y = width / 2 + r
    side = np.arange(0.0, depth + step / 2, step)
    ends = np.arange(-y, y + step / 2, step)
    pts = np.concatenate([np.column_stack([side, np.full(side.size, y)]),
                          np.column_stack([side, np.full(side.size, -y)]),
                          np.column_stack([np.full(ends.size, depth + r), ends])])
    c, s = math.cos(heading), math.sin(heading)
    rot = np.array([[c, s], [-s, c]])
    centers = pts @ rot
    radii = np.full(centers.shape[0], r)
    start = np.array([-250.0, 0.0]) @ rot
    goal = np.array([depth + 2 * r + 200.0, 0.0]) @ rot
    margin = 20.0
    guide = Guide(centers, radii, Shapes(), margin)
    assert guide.blocked(start[None], goal[None])[0]
    route = guide.route(start, goal)
    assert route is not None
    np.testing.assert_allclose(route[-1], goal)
    length = float(np.sum(np.hypot(*np.diff(np.vstack([start, route]), axis=0).T)))
    assert length > float(np.hypot(*(goal - start)))
    # Octagons circumscribe the inflated disks, so the route keeps the whole margin.
    assert _route_clearance(route, start, ShapeIndex(Shapes()), centers, radii) >= margin - 1e-6


@settings(max_examples=25, deadline=None)
@given(st.floats(400.0, 800.0), st.floats(0.2, 0.45))
def test_guide_stays_inside_an_l_fence(size: float, arm: float) -> None:
    h = arm * size
    fence = Fence(vertices=np.array([[0.0, 0.0], [size, 0.0], [size, h], [h, h], [h, size],
                                     [0.0, size]]))
    shapes = Shapes(fence=fence)
    # The straight line x + y = size passes the inner corner (h, h) outside the fence.
    start, goal = np.array([size - 40.0, 40.0]), np.array([40.0, size - 40.0])
    assert not ShapeIndex(shapes).violation(np.array([start, goal])).any()
    guide = Guide(np.zeros((0, 2)), np.zeros(0), shapes, 10.0)
    route = guide.route(start, goal)
    assert route is not None and route.shape[0] >= 2  # round the inner corner
    assert _route_clearance(route, start, ShapeIndex(shapes), np.zeros((0, 2)), np.zeros(0)) >= 10.0 - 1e-6


def test_guide_direct_when_in_sight_and_none_when_walled_in() -> None:
    guide = Guide(np.array([[0.0, 500.0]]), np.array([20.0]), Shapes(), 20.0)
    route = guide.route(np.zeros(2), np.array([300.0, 0.0]))
    assert route is not None and route.shape == (1, 2)
    walled = Guide(np.zeros((0, 2)), np.zeros(0),
                   Shapes((rect(-100, -100, 200, 10), rect(-100, 90, 200, 10),
                           rect(-100, -100, 10, 200), rect(90, -100, 10, 200))), 5.0)
    assert walled.route(np.zeros(2), np.array([300.0, 0.0])) is None


def test_stub_world_counts_entries_into_every_hazard() -> None:
    from companion.config import GeoPoint
    from companion.geodesy import EnuFrame
    from sitl_stub.world import World

    start = np.array([[0.0, 0.0, 20.0], [0.0, 100.0, 20.0], [0.0, -100.0, 20.0]])
    world = World(EnuFrame(GeoPoint(-35.0, 149.0, 500.0)), start)
    fence = Fence(vertices=rect(-50, -150, 300, 300))
    world.set_hazards(np.array([[100.0, 0.0]]), np.array([10.0]),
                      Shapes((rect(90, 90, 20, 20),), fence))
    assert not world.in_danger.any()
    world.ground[:] = 0.0  # airborne at 20 m: no ground friction
    world.motors[:] = True
    world.h_vel[:] = [[10.0, 0.0], [10.0, 0.0], [-10.0, 0.0]]  # into the disk, the polygon, out
    world.step(0.0)
    for k in range(1, 200):
        world.step(k * 0.1)
    assert world.danger_entries.tolist() == [1, 1, 1]
    assert world.in_danger[2]  # still outside the fence
