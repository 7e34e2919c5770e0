"""The global guide: shortest routes on a visibility graph (shapely + scipy.sparse.csgraph).

Obstacles (circles and polygons) are inflated by ``margin_m``, the fence is deflated by it, and
the free region is what remains. The graph's nodes are the free region's vertices, its edges the
vertex pairs whose segment lies in the free region; a route query adds the start and the goal
and runs Dijkstra. The graph is built once per geometry; routes are cached per vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from companion.geometry.shapes import Shapes, fence_polygon, make_polygon

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

CIRCLE_SIDES = 8  # inflated circles become octagons circumscribing the inflated disk
ALL_PAIRS_MAX_NODES = 300  # up to this many nodes every pair is tested for an edge ...
MAX_EDGE_M = 250.0  # ... beyond it only pairs this close (a large field stays tractable)
OPEN_FIELD_PAD_M = 1000.0  # without a fence the free region is the bounding box padded by this
SIGHT_MARGIN_FACTOR = 0.5  # "in sight": the segment clears obstacles by half the margin
_EPS = 1e-9


class _Region:
    """Where a segment may run: inside ``area`` (fence or box), through no blocked part's inside."""

    def __init__(self, area: shapely.Geometry, blocked: shapely.Geometry) -> None:
        self.area = area
        self.parts = np.asarray(shapely.get_parts(blocked), dtype=object).reshape(-1)
        self.tree = shapely.STRtree(self.parts) if self.parts.size else None
        self.free = shapely.difference(area, blocked) if self.parts.size else area
        shapely.prepare(self.area)
        shapely.prepare(self.free)

    def covers(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """True where the segment a-b stays in the free region (touching its boundary is fine)."""
        if not a.shape[0]:
            return np.zeros(0, dtype=bool)
        same = np.hypot(*(a - b).T) < _EPS
        b = np.where(same[:, None], b + _EPS, b)  # a zero-length segment is the point itself
        lines = np.asarray(shapely.linestrings(np.stack([a, b], axis=1)), dtype=object).reshape(-1)
        out: BoolArray = np.asarray(shapely.covers(self.area, lines), dtype=bool).reshape(-1)
        if self.tree is not None:
            # Only the parts near a segment are tested, and only their inside blocks it.
            li, pk = self.tree.query(lines, predicate="intersects")
            if li.size:
                inside = np.asarray(shapely.relate_pattern(self.parts[pk], lines[li], "T********"),
                                    dtype=bool)
                out[li[inside]] = False
        return out


class Guide:
    """Visibility-graph routes around inflated obstacles inside the deflated fence.

    The graph's edges are tested in chunks (``build``), so a large field is prepared over
    several calls without one long pause; routes are available once it is complete.
    """

    def __init__(
        self, centers: FloatArray, radii: FloatArray, shapes: Shapes, margin_m: float,
        extent: FloatArray | None = None,
    ) -> None:
        centers = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
        radii = np.asarray(radii, dtype=np.float64).reshape(-1)
        self.margin_m = margin_m
        self.active = bool(radii.size or not shapes.empty)
        self.region = self._region(centers, radii, shapes, margin_m, extent)
        self.sight = self._region(centers, radii, shapes, SIGHT_MARGIN_FACTOR * margin_m, extent)
        self.nodes = self._nodes()
        self._pairs = self._candidate_pairs()
        self._next = 0
        self._kept: list[IntArray] = []
        self.edges = np.zeros((0, 2), dtype=np.int64)
        self.weights = np.zeros(0)
        self._node_tree = cKDTree(self.nodes) if self.nodes.shape[0] else None

    @classmethod
    def from_inputs(cls, i: GuideInputs) -> Guide:
        """The Guide of a GuideInputs (the planner's geometry at the time)."""
        return cls(i.centers, i.radii, i.shapes, i.margin_m, extent=i.extent)

    @property
    def ready(self) -> bool:
        """True once every candidate edge has been tested."""
        return bool(self._next >= self._pairs.shape[0])

    def build(self, max_pairs: int | None = None) -> bool:
        """Test up to ``max_pairs`` more candidate edges (all if None); True when complete."""
        if self.ready:
            return True
        stop = self._pairs.shape[0] if max_pairs is None else min(self._pairs.shape[0],
                                                                  self._next + max_pairs)
        chunk = self._pairs[self._next:stop]
        ok = self.region.covers(self.nodes[chunk[:, 0]], self.nodes[chunk[:, 1]])
        self._kept.append(chunk[ok])
        self._next = stop
        if self.ready:
            self.edges = np.concatenate(self._kept) if self._kept else np.zeros((0, 2), dtype=np.int64)
            d = self.nodes[self.edges[:, 0]] - self.nodes[self.edges[:, 1]]
            self.weights = np.hypot(d[:, 0], d[:, 1])
            self._kept = []
        return self.ready

    @property
    def free(self) -> shapely.Geometry:
        """The free region (for tests and plots inside this package)."""
        return self.region.free

    # -- construction ---------------------------------------------------------------------

    @staticmethod
    def _region(
        centers: FloatArray, radii: FloatArray, shapes: Shapes, margin: float,
        extent: FloatArray | None,
    ) -> _Region:
        """The region a route may use: fence (or a padded box) minus every inflated obstacle."""
        # Octagons circumscribing the inflated disk: their edges never cut into it.
        grow = (radii + margin) / math.cos(math.pi / CIRCLE_SIDES)
        disks = [shapely.Point(c).buffer(float(r), quad_segs=CIRCLE_SIDES // 4)
                 for c, r in zip(centers, grow, strict=True)]
        polys = [make_polygon(v).buffer(margin, join_style="mitre", mitre_limit=2.0)
                 for v in shapes.polygons]
        blocked = shapely.union_all([*disks, *polys])
        if shapes.fence is not None:
            area = fence_polygon(shapes.fence).buffer(-margin)
        else:
            pts = [c for c in centers] + [v for p in shapes.polygons for v in p]
            if extent is not None:
                pts += list(np.asarray(extent, dtype=np.float64).reshape(-1, 2))
            xy = np.array(pts).reshape(-1, 2) if pts else np.zeros((1, 2))
            lo = xy.min(axis=0) - OPEN_FIELD_PAD_M - float(grow.max(initial=0.0))
            hi = xy.max(axis=0) + OPEN_FIELD_PAD_M + float(grow.max(initial=0.0))
            area = shapely.box(lo[0], lo[1], hi[0], hi[1])
        return _Region(area, blocked)

    def _nodes(self) -> FloatArray:
        """Vertices of the free region's rings, less the convex corners of its outer boundary."""
        free = self.region.free
        parts = shapely.get_parts(free)
        rings = [*shapely.get_exterior_ring(parts), *[r for p in parts for r in p.interiors]]
        if not rings:
            return np.zeros((0, 2))
        # A ring's last coordinate repeats its first.
        xy = np.concatenate([shapely.get_coordinates(r)[:-1] for r in rings])
        xy = np.unique(xy, axis=0)
        # Corners on the convex hull of the free region are never on a shortest route.
        hull = shapely.convex_hull(free).boundary
        keep = ~shapely.dwithin(hull, shapely.points(xy), 1e-6)
        out: FloatArray = xy[keep]
        return out

    def _candidate_pairs(self) -> IntArray:
        """Node pairs to test for an edge: all of them, or in a large field the near ones."""
        v = self.nodes.shape[0]
        if v < 2:
            return np.zeros((0, 2), dtype=np.int64)
        if v <= ALL_PAIRS_MAX_NODES:
            a, b = np.triu_indices(v, 1)
            return np.column_stack([a, b]).astype(np.int64)
        out: IntArray = cKDTree(self.nodes).query_pairs(MAX_EDGE_M, output_type="ndarray").astype(np.int64)
        return out

    # -- queries --------------------------------------------------------------------------

    def visible(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """True where b is in sight from a: the segment clears the obstacles by half the margin."""
        return self.sight.covers(np.asarray(a, dtype=np.float64).reshape(-1, 2),
                                 np.asarray(b, dtype=np.float64).reshape(-1, 2))

    def blocked(self, a: FloatArray, b: FloatArray) -> BoolArray:
        """True where the segment a-b leaves the free region (a route is needed)."""
        return ~self.region.covers(np.asarray(a, dtype=np.float64).reshape(-1, 2),
                                   np.asarray(b, dtype=np.float64).reshape(-1, 2))

    def _into_free(self, p: FloatArray) -> FloatArray:
        """``p`` itself if it is in the free region, else the nearest free point."""
        pt = shapely.Point(p)
        if bool(shapely.covers(self.region.free, pt)):
            return p
        near = shapely.get_coordinates(shapely.shortest_line(self.region.free, pt))[0]
        return np.asarray(near, dtype=np.float64)

    def route(self, start: FloatArray, goal: FloatArray) -> FloatArray | None:
        """Waypoints (K, 2) from ``start`` (excluded) to ``goal`` (last), or None if none exists.

        A start or goal inside the inflated margin is joined to the nearest free point. The
        graph is completed first if ``build`` has not finished it.
        """
        self.build()
        start = np.asarray(start, dtype=np.float64).reshape(2)
        goal = np.asarray(goal, dtype=np.float64).reshape(2)
        s, g = self._into_free(start), self._into_free(goal)
        tail = [goal] if np.hypot(*(g - goal)) > _EPS else []
        if not self.blocked(s[None], g[None])[0]:
            return np.array([*([s] if np.hypot(*(s - start)) > _EPS else []), g, *tail])
        v = self.nodes.shape[0]
        if v == 0:
            return None
        cand = np.arange(v)
        if v > ALL_PAIRS_MAX_NODES and self._node_tree is not None:
            cand = np.union1d(self._node_tree.query_ball_point(s, MAX_EDGE_M),
                              self._node_tree.query_ball_point(g, MAX_EDGE_M)).astype(np.int64)
        ends = np.array([s, g])
        rows = [self.edges[:, 0], self.edges[:, 1]]
        cols = [self.edges[:, 1], self.edges[:, 0]]
        w = [self.weights, self.weights]
        for e, idx in ((0, v), (1, v + 1)):
            seen = cand[self.region.covers(np.repeat(ends[e:e + 1], cand.size, axis=0),
                                           self.nodes[cand])]
            d = np.hypot(*(self.nodes[seen] - ends[e]).T)
            rows += [np.full(seen.size, idx), seen]
            cols += [seen, np.full(seen.size, idx)]
            w += [d, d]
        graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))),
                           shape=(v + 2, v + 2)).tocsr()
        dist, pred = dijkstra(graph, directed=True, indices=v, return_predecessors=True)
        if not math.isfinite(float(dist[v + 1])):
            return None
        path = []
        k = v + 1
        while k != v and k >= 0:  # predecessors lead back to the start node
            path.append(k)
            k = int(pred[k])
        pts = np.vstack([self.nodes, ends])[path[::-1]]
        head = [s] if np.hypot(*(s - start)) > _EPS else []
        return np.array([*head, *pts, *tail])


@dataclass(frozen=True)
class GuideInputs:
    """What a Guide is built from (the planner's geometry when the job was taken)."""

    centers: FloatArray
    radii: FloatArray
    shapes: Shapes
    margin_m: float
    extent: FloatArray


@dataclass(frozen=True)
class GuideJob:
    """Guide work taken on the control loop, runnable in another thread (``run``).

    Thread contract: ``run`` builds the Guide (when ``inputs`` is set) and plans routes on
    its free region only; the loop meanwhile uses only the Guide's ``visible`` (its sight
    region), a different set of GEOS objects. Nothing of the planner is touched.
    """

    generation: int  # the planner's geometry generation: a result for an older one is dropped
    inputs: GuideInputs | None  # build the Guide from these, or ...
    guide: Guide | None  # ... plan on this one
    vids: IntArray
    starts: FloatArray  # (K, 2) ENU m
    goals: FloatArray  # (K, 2) ENU m

    def run(self) -> GuideResult:
        """Build the Guide if asked, complete its graph, and plan a route per vehicle."""
        guide = self.guide
        if guide is None:
            assert self.inputs is not None
            guide = Guide.from_inputs(self.inputs)
        guide.build()
        routes: list[FloatArray | None] = []
        if self.vids.size:
            blocked = guide.blocked(self.starts, self.goals)
            for k, blk in enumerate(blocked.tolist()):
                routes.append(guide.route(self.starts[k], self.goals[k]) if blk else None)
        return GuideResult(self.generation, guide, self.vids, self.goals, routes)


@dataclass(frozen=True)
class GuideResult:
    """A finished GuideJob: the Guide and a route (or None: in sight, or no way) per vehicle."""

    generation: int
    guide: Guide
    vids: IntArray
    goals: FloatArray  # the goals the routes lead to (a goal changed since: route dropped)
    routes: list[FloatArray | None]
