"""Polygons and the fence on shapely (GEOS): vectorised clearance and inside tests, numpy out.

Obstacle polygons (and polygon exclusion zones) forbid their inside; the fence forbids its
outside. Every answer is a numpy array in ENU metres: no shapely object leaves this package.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# A circular fence becomes a polygon with 4 x this many vertices on the circle: at 500 m its
# edges lie at most 0.15 m inside the circle (conservative: the polygon is the fence).
FENCE_CIRCLE_QUAD_SEGS = 32
_EPS = 1e-9


@dataclass(frozen=True)
class Fence:
    """The inclusion zone: a polygon ``vertices`` (K, 2), or a circle ``center`` (2,) and ``radius_m``."""

    vertices: FloatArray | None = None
    center: FloatArray | None = None
    radius_m: float = 0.0


@dataclass(frozen=True)
class Shapes:
    """Polygon obstacles and exclusion zones (each (K, 2) ENU vertices) and the optional fence."""

    polygons: tuple[FloatArray, ...] = ()
    fence: Fence | None = None
    names: tuple[str, ...] = field(default=())

    @property
    def empty(self) -> bool:
        """True when there is neither a polygon nor a fence."""
        return not self.polygons and self.fence is None


def polygon_problem(vertices: FloatArray) -> str | None:
    """Why ``vertices`` (K, 2) is not a usable simple polygon, or None if it is."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 2)
    if v.shape[0] >= 2 and np.allclose(v[0], v[-1]):
        v = v[:-1]  # a ring given closed is the same ring
    if v.shape[0] < 3:
        return f"a polygon needs at least 3 vertices, got {v.shape[0]}"
    poly = shapely.Polygon(v)
    if not poly.is_valid:
        return f"not a simple polygon ({shapely.is_valid_reason(poly)})"
    if poly.area <= _EPS:
        return "the polygon has no area"
    return None


def make_polygon(vertices: FloatArray) -> shapely.Polygon:
    """The shapely polygon of a vertex array (closing vertex optional)."""
    return shapely.Polygon(np.asarray(vertices, dtype=np.float64).reshape(-1, 2))


def fence_polygon(fence: Fence) -> shapely.Polygon:
    """The fence as one shapely polygon (a circle as a fine inscribed polygon)."""
    if fence.vertices is not None:
        return make_polygon(fence.vertices)
    assert fence.center is not None
    return shapely.Point(fence.center).buffer(fence.radius_m, quad_segs=FENCE_CIRCLE_QUAD_SEGS)


def ring_ccw(vertices: FloatArray) -> FloatArray:
    """The vertices (K, 2) of a simple polygon in counter-clockwise order, no closing vertex."""
    poly = shapely.geometry.polygon.orient(make_polygon(vertices), sign=1.0)
    out: FloatArray = np.asarray(poly.exterior.coords, dtype=np.float64)[:-1]
    return out


def fence_ring(fence: Fence) -> FloatArray:
    """The fence's vertices (K, 2), counter-clockwise (a circle as fence_polygon's ring)."""
    out: FloatArray = np.asarray(shapely.geometry.polygon.orient(fence_polygon(fence), sign=1.0)
                                 .exterior.coords, dtype=np.float64)[:-1]
    return out


def _points(p: FloatArray) -> NDArray[np.object_]:
    out: NDArray[np.object_] = np.asarray(
        shapely.points(np.asarray(p, dtype=np.float64).reshape(-1, 2)), dtype=object).reshape(-1)
    return out


class ShapeIndex:
    """The shapely side of Shapes: an STRtree over polygons, prepared geometry, and the fence.

    Shape codes: polygon k is k, the fence is ``n_polygons``.
    """

    def __init__(self, shapes: Shapes) -> None:
        self.shapes = shapes
        self.polys = np.array([make_polygon(v) for v in shapes.polygons], dtype=object)
        self.n_polygons = int(self.polys.shape[0])
        self.rings = shapely.get_exterior_ring(self.polys) if self.n_polygons else self.polys
        for g in self.polys:
            shapely.prepare(g)
        self.tree = shapely.STRtree(self.polys) if self.n_polygons else None
        self.fence = fence_polygon(shapes.fence) if shapes.fence is not None else None
        self.fence_ring = self.fence.exterior if self.fence is not None else None
        if self.fence is not None:
            shapely.prepare(self.fence)
        self._cores: dict[float, shapely.Geometry] = {}
        # Escape targets: the smallest circle around each polygon (Algorithm 2 needs a disk).
        if self.n_polygons:
            mbc = shapely.minimum_bounding_circle(self.polys)
            self.disk_centers: FloatArray = shapely.get_coordinates(shapely.centroid(mbc))
            self.disk_radii: FloatArray = np.asarray(shapely.minimum_bounding_radius(self.polys),
                                                     dtype=np.float64)
            self.centroids: FloatArray = shapely.get_coordinates(shapely.centroid(self.polys))
        else:
            self.disk_centers = np.zeros((0, 2))
            self.disk_radii = np.zeros(0)
            self.centroids = np.zeros((0, 2))

    @property
    def has_fence(self) -> bool:
        """True when a fence is set."""
        return self.fence is not None

    def polygon_pairs(self, p: FloatArray, reach: float) -> tuple[IntArray, IntArray]:
        """(rows, polygons) with the point inside the polygon or within ``reach`` of it."""
        if self.tree is None or not p.shape[0]:
            z = np.zeros(0, dtype=np.int64)
            return z, z
        hit = self.tree.query(_points(p), predicate="dwithin", distance=reach)
        return hit[0].astype(np.int64), hit[1].astype(np.int64)

    def fence_rows(self, p: FloatArray, reach: float) -> IntArray:
        """Rows outside the fence or within ``reach`` of its boundary."""
        if self.fence is None or not p.shape[0]:
            return np.zeros(0, dtype=np.int64)
        core = self._cores.get(reach)
        if core is None:
            core = self.fence.buffer(-reach)
            shapely.prepare(core)
            self._cores[reach] = core
        inner = shapely.contains_xy(core, p[:, 0], p[:, 1])
        out: IntArray = np.nonzero(~inner)[0].astype(np.int64)
        return out

    def polygon_clearance(self, p: FloatArray, k: IntArray) -> tuple[FloatArray, FloatArray]:
        """Signed clearance (negative inside) of points p (M, 2) to polygons k, and the outward unit."""
        if not k.size:
            return np.zeros(0), np.zeros((0, 2))
        inside = shapely.contains_xy(self.polys[k], p[:, 0], p[:, 1])
        return self._signed(p, self.rings[k], inside, self.centroids[k], outward=True)

    def fence_clearance(self, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Signed clearance (negative outside) of points p (M, 2) to the fence, and the inward unit."""
        if self.fence is None or not p.shape[0]:
            return np.full(p.shape[0], np.inf), np.zeros((p.shape[0], 2))
        outside = ~shapely.contains_xy(self.fence, p[:, 0], p[:, 1])
        centre = shapely.get_coordinates(self.fence.centroid)
        rings = np.full(p.shape[0], self.fence_ring, dtype=object)
        return self._signed(p, rings, outside, np.repeat(centre, p.shape[0], axis=0), outward=False)

    @staticmethod
    def _signed(
        p: FloatArray, rings: NDArray[np.object_], bad: BoolArray, centre: FloatArray, *,
        outward: bool,
    ) -> tuple[FloatArray, FloatArray]:
        """Clearance (negative on the forbidden side) and the unit towards the allowed side."""
        seg = shapely.get_coordinates(shapely.shortest_line(rings, _points(p))).reshape(-1, 2, 2)
        q = seg[:, 0]
        delta = p - q
        d = np.hypot(delta[:, 0], delta[:, 1])
        sign = np.where(bad, -1.0, 1.0)
        unit = sign[:, None] * delta / np.maximum(d, _EPS)[:, None]
        on = d < 1e-6
        if on.any():
            # On the boundary itself: away from the polygon's centre (towards it for the fence).
            away = p[on] - centre[on]
            away = away if outward else -away
            unit[on] = away / np.maximum(np.hypot(away[:, 0], away[:, 1]), _EPS)[:, None]
        return sign * d, unit

    def violation(self, p: FloatArray) -> BoolArray:
        """True where a point is inside an obstacle polygon or outside the fence."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        out = np.zeros(p.shape[0], dtype=bool)
        for g in self.polys:
            out |= np.asarray(shapely.contains_xy(g, p[:, 0], p[:, 1]), dtype=bool)
        if self.fence is not None:
            out |= ~np.asarray(shapely.contains_xy(self.fence, p[:, 0], p[:, 1]), dtype=bool)
        return out

    def min_clearance(self, p: FloatArray) -> FloatArray:
        """Smallest signed clearance of each point to every polygon and the fence (inf if none)."""
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        out = np.full(p.shape[0], np.inf)
        if not p.shape[0]:
            return out
        pts = _points(p)
        for g, ring in zip(self.polys, self.rings, strict=True):
            d = shapely.distance(ring, pts)
            inside = shapely.contains_xy(g, p[:, 0], p[:, 1])
            out = np.minimum(out, np.where(inside, -d, d))
        if self.fence is not None:
            d = shapely.distance(self.fence_ring, pts)
            outside = ~shapely.contains_xy(self.fence, p[:, 0], p[:, 1])
            out = np.minimum(out, np.where(outside, -d, d))
        return out


def circles_violation(p: FloatArray, centers: FloatArray, radii: FloatArray) -> BoolArray:
    """True where a point (N, 2) lies inside one of the disks (centres (M, 2), radii (M,))."""
    p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
    if not radii.shape[0]:
        return np.zeros(p.shape[0], dtype=bool)
    d = np.hypot(p[:, None, 0] - centers[None, :, 0], p[:, None, 1] - centers[None, :, 1])
    out: BoolArray = np.asarray((d < radii[None, :]).any(axis=1), dtype=bool)
    return out


def vertices_of(polys: Sequence[FloatArray]) -> FloatArray:
    """Every vertex of ``polys`` stacked (K, 2) (plot limits, tests)."""
    if not polys:
        return np.zeros((0, 2))
    return np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1, 2) for v in polys])
