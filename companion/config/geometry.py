"""[[obstacle]] circles and polygons, exclusion zones and the [fence]: read, then checked against
each other and the vehicles' starts, goals and routes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from companion.config.points import Point, read_point
from companion.config.reader import Context, Reader
from companion.config.vehicles import MissionSource, VehicleConfig
from companion.geodesy import GeoPoint


@dataclass(frozen=True)
class ObstacleConfig:
    """A circular obstacle with its danger radius r_o."""

    center: Point
    danger_radius_m: float
    name: str = ""


@dataclass(frozen=True)
class PolygonConfig:
    """A polygon obstacle: its vertices (at least 3, a simple ring); inside it is danger."""

    vertices: tuple[Point, ...]
    name: str = ""


@dataclass(frozen=True)
class ZoneConfig:
    """A fence or an exclusion zone: a polygon, or a circle (``center`` and ``radius_m``)."""

    polygon: tuple[Point, ...] = ()
    center: Point | None = None
    radius_m: float = 0.0
    name: str = ""


@dataclass(frozen=True)
class GeometryConfig:
    """Polygon obstacles, the ``[fence]`` inclusion zone and its ``[[fence.exclusion]]`` zones."""

    polygons: tuple[PolygonConfig, ...] = ()
    fence: ZoneConfig | None = None
    exclusions: tuple[ZoneConfig, ...] = ()
    fence_source: MissionSource = ""  # "autopilot": the fence is downloaded from the vehicles

    @property
    def empty(self) -> bool:
        """True when there is no polygon, fence or exclusion zone."""
        return not self.polygons and self.fence is None and not self.exclusions


def read_obstacle(r: Reader) -> ObstacleConfig | None:
    if "polygon" in r.table:
        return None  # read by _polygon_obstacle
    center = read_point(r.sub("center"), horizontal=True)
    if "center" not in r.table:
        r.error("center", "is required")
    if "danger_radius_m" not in r.table:
        r.error("danger_radius_m", "is required")
    radius = r.number("danger_radius_m", 1.0, lo=0.0, lo_open=True)
    o = ObstacleConfig(center=center or Point(enu=(0.0, 0.0, 0.0)), danger_radius_m=radius,
                       name=r.string("name", ""))
    r.done()
    return o if center is not None else None


def _vertices(r: Reader, name: str) -> tuple[Point, ...]:
    """An array of ``{east_m, north_m}`` or ``{lat_deg, lon_deg}`` vertices."""
    out = []
    for vr in r.tables(name):
        pt = read_point(vr, horizontal=True)
        if pt is not None:
            out.append(pt)
    return tuple(out)


def _polygon_obstacle(r: Reader) -> PolygonConfig | None:
    if "polygon" not in r.table:
        return None
    for k in ("center", "danger_radius_m"):
        if k in r.table:
            r.used.add(k)
            r.error(k, "not allowed with polygon (the polygon is the danger area)")
    verts = _vertices(r, "polygon")
    name = r.string("name", "")
    r.done()
    return PolygonConfig(verts, name)


def _zone(r: Reader) -> ZoneConfig | None:
    """A fence or exclusion zone: ``polygon = [...]`` or ``center`` and ``radius_m``."""
    name = r.string("name", "")
    if "polygon" in r.table:
        for k in ("center", "radius_m"):
            if k in r.table:
                r.used.add(k)
                r.error(k, "give either polygon or center and radius_m, not both")
        z = ZoneConfig(polygon=_vertices(r, "polygon"), name=name)
        r.done()
        return z
    center = read_point(r.sub("center"), horizontal=True)
    if "center" not in r.table:
        r.error("center", "is required (or give polygon)")
    if "radius_m" not in r.table:
        r.error("radius_m", "is required (or give polygon)")
    radius = r.number("radius_m", 1.0, lo=0.0, lo_open=True)
    r.done()
    return ZoneConfig(center=center, radius_m=radius, name=name) if center is not None else None


def read_geometry(fence_r: Reader | None, obstacle_readers: list[Reader],
              fence_source: MissionSource = "") -> GeometryConfig:
    polygons = tuple(p for p in (_polygon_obstacle(t) for t in obstacle_readers) if p is not None)
    fence = None
    exclusions: list[ZoneConfig] = []
    if fence_r is not None and "source" in fence_r.table:
        fence_source = fence_r.choice("source", "", ("", "autopilot"))
        if fence_source:
            fence_r.done()  # the autopilot's fence replaces every zone: nothing else is read
            return GeometryConfig(polygons, None, (), fence_source)
    if fence_r is not None:
        exclusion_readers = list(fence_r.tables("exclusion"))
        has_zone = "polygon" in fence_r.table or "center" in fence_r.table
        if not has_zone and "radius_m" not in fence_r.table:
            fence_r.used.add("name")  # [fence] with exclusion zones only: no inclusion zone
            fence_r.done()
        else:
            fence_r.table = {k: v for k, v in fence_r.table.items() if k != "exclusion"}
            fence = _zone(fence_r)
        exclusions = [z for z in (_zone(t) for t in exclusion_readers) if z is not None]
    return GeometryConfig(polygons, fence, tuple(exclusions), fence_source)


def geometry_uses_geo(g: GeometryConfig) -> bool:
    zones = [*([g.fence] if g.fence else []), *g.exclusions]
    pts = [v for p in g.polygons for v in p.vertices] + [v for z in zones for v in z.polygon]
    pts += [z.center for z in zones if z.center is not None]
    return any(p.geo is not None for p in pts)


def check_geometry(
    ctx: Context,
    origin: GeoPoint | None,
    vehicles: list[VehicleConfig],
    obstacles: list[ObstacleConfig],
    g: GeometryConfig,
    obstacle_readers: list[Reader],
) -> None:
    """Polygons simple with >= 3 vertices; no start or goal in danger or outside the fence."""
    import numpy as np

    from companion.geodesy import EnuFrame
    from companion.geometry.shapes import polygon_problem

    frame = EnuFrame(origin) if origin is not None else None

    def xy(p: Point) -> tuple[float, float]:
        if p.enu is not None:
            return p.enu[0], p.enu[1]
        assert p.geo is not None and frame is not None
        e = frame.point(p.geo)
        return float(e[0]), float(e[1])

    def ring(pts: tuple[Point, ...]) -> Any:
        return np.array([xy(p) for p in pts], dtype=np.float64).reshape(-1, 2)

    poly_keys = [f"obstacle[{i}].polygon" for i, t in enumerate(obstacle_readers)
                 if "polygon" in t.table]
    bad = False
    shapes: list[tuple[str, Any]] = []  # (key, (K, 2) vertices) of the forbidden polygons
    for key, pc in zip(poly_keys, g.polygons, strict=True):
        why = polygon_problem(ring(pc.vertices))
        if why:
            ctx.error(key, why)
            bad = True
        shapes.append((key, ring(pc.vertices)))
    zones = [("fence", g.fence)] if g.fence else []
    zones += [(f"fence.exclusion[{j}]", z) for j, z in enumerate(g.exclusions)]
    for key, z in zones:
        if z.polygon:
            why = polygon_problem(ring(z.polygon))
            if why:
                ctx.error(f"{key}.polygon", why)
                bad = True
            if key != "fence":
                shapes.append((f"{key}.polygon", ring(z.polygon)))
    if bad:
        return
    import shapely

    from companion.geometry.shapes import Fence, fence_polygon, make_polygon

    forbidden = [(k, make_polygon(v)) for k, v in shapes]
    forbidden += [(f"obstacle[{i}]", shapely.Point(xy(o.center)).buffer(o.danger_radius_m))
                  for i, o in enumerate(obstacles)]
    forbidden += [(f"fence.exclusion[{j}]", shapely.Point(xy(z.center)).buffer(z.radius_m))
                  for j, z in enumerate(g.exclusions) if z.center is not None]
    fence = None
    if g.fence is not None and g.fence.polygon:
        fence = make_polygon(ring(g.fence.polygon))
    elif g.fence is not None and g.fence.center is not None:
        # The same polygon the planner and the judge use for a circular fence.
        fence = fence_polygon(Fence(center=np.array(xy(g.fence.center)), radius_m=g.fence.radius_m))
    for i, v in enumerate(vehicles):
        points: list[tuple[str, Point | None]] = [("start", v.start)]
        if v.route:
            points += [(f"route[{k}]", rp.point) for k, rp in enumerate(v.route)]
        elif v.goal_given:
            points.append(("goal", v.goal))
        for what, pt in points:
            if pt is None:
                continue
            why = point_problem(xy(pt), forbidden, fence)
            if why:
                ctx.error(f"vehicle[{i}].{what}", why)


def point_problem(p: tuple[float, float], forbidden: list[tuple[str, Any]], fence: Any) -> str:
    """Why a point cannot be a target ('' if it can): inside a danger area, outside the fence."""
    import shapely

    here = shapely.Point(p)
    for key, shape in forbidden:
        if shape.intersects(here):
            return f"inside {key}"
    if fence is not None and not fence.contains(here):
        return "outside the fence"
    return ""
