"""Seeded benchmark scenarios: pairs, circles, fields, pockets, polygons, fences, crowds, traffic, layers.

Every scenario is a pure function of (family, seed): ``make(Spec)`` rebuilds it anywhere, so a
failing case is reproduced from the two numbers printed in the results.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import PlannerConfig
from companion.geometry.shapes import Fence, ShapeIndex, Shapes
from companion.planner import Obstacles
from companion.scenario import DEFAULT_HOME, Scenario

FloatArray = NDArray[np.float64]

FAMILIES = ("crossing", "head-on", "circle", "dense", "pocket", "polygons", "fenced", "crowded",
            "traffic", "layered")
ALT_M = 20.0
MIN_GAP_M = 50.0  # starts (and goals) at least this far apart: well outside r_u = 15 m
CIRCLE_ARC_M = 50.0  # neighbouring circle-swap starts at least this far apart along the circle
MAX_TRIES = 2000  # rejection sampling attempts per point before the field is re-drawn

# Counts per family of the two runs; the full run has at least 500 scenarios (the issue).
FULL_COUNTS = {"crossing": 150, "head-on": 130, "circle": 60, "dense": 180,
               "pocket": 40, "polygons": 40, "fenced": 40, "crowded": 40, "traffic": 40,
               "layered": 40}
QUICK_COUNTS = {"crossing": 8, "head-on": 8, "circle": 4, "dense": 8,
                "pocket": 4, "polygons": 4, "fenced": 4, "crowded": 4, "traffic": 4, "layered": 4}
# Manned traffic and altitude layers (docs/benchmarks.md).
AIRCRAFT_SPEED_MPS = (50.0, 70.0)
AIRCRAFT_SAFE_ABOVE_M = (150.0, 300.0)  # "safe height" aircraft fly this far above the swarm
# An aircraft is first heard this long before it reaches the area (a 300 m side step at
# 10 m/s takes 30 s, the look-ahead is 30 s): UAVs anywhere in the area can keep clear.
AIRCRAFT_LEAD_S = (60.0, 90.0)
LAYER_GAP_M = 60.0  # the layered family's layers are this far apart in height
QUICK_CIRCLE_MAX_N = 16  # the quick run keeps its circles small to stay within its budget


@dataclass(frozen=True)
class Spec:
    """One scenario's identity: its family, seed and the parameters drawn from that seed."""

    family: str
    seed: int
    n: int
    m: int
    params: tuple[tuple[str, float], ...]

    @property
    def name(self) -> str:
        """A short stable label, e.g. ``dense-17``."""
        return f"{self.family}-{self.seed}"


@dataclass(frozen=True)
class Case:
    """A built scenario with its spec and the time limit the vehicles have to arrive."""

    spec: Spec
    scenario: Scenario
    time_limit_s: float


def _rng(family: str, seed: int) -> np.random.Generator:
    # Family index in the seed sequence: crossing-3 and dense-3 are unrelated draws.
    return np.random.default_rng([FAMILIES.index(family), seed])


def _scenario(starts: FloatArray, goals: FloatArray, obstacles: Obstacles,
              depart: FloatArray | None = None, shapes: Shapes | None = None,
              alts: FloatArray | None = None) -> Scenario:
    n = starts.shape[0]
    up = np.full(n, ALT_M) if alts is None else alts
    s3 = np.column_stack([starts, up])
    g3 = np.column_stack([goals, up])
    return Scenario(
        origin=DEFAULT_HOME,
        ids=np.arange(1, n + 1, dtype=np.int64),
        starts=s3,
        goals=g3,
        obstacles=obstacles,
        obstacle_names=tuple(f"o{k + 1}" for k in range(obstacles.m)),
        depart_s=np.zeros(n) if depart is None else depart,
        shapes=shapes or Shapes(),
    )


def _unit(a: float) -> FloatArray:
    return np.array([math.cos(a), math.sin(a)])


def crossing(seed: int) -> tuple[Spec, Scenario]:
    """Two UAVs whose straight paths cross at an angle of 20-160 deg, timed to meet there."""
    rng = _rng("crossing", seed)
    angle = float(rng.uniform(math.radians(20), math.radians(160)))
    leg = float(rng.uniform(300.0, 600.0))
    offset = float(rng.uniform(-30.0, 30.0))  # how much earlier UAV 2 reaches the crossing
    heading = float(rng.uniform(0.0, 2 * math.pi))
    depart = float(rng.choice([0.0, 0.0, rng.uniform(0.0, 5.0)]))
    u1, u2 = _unit(heading), _unit(heading + angle)
    a1, a2 = leg / 2, leg / 2 - offset
    starts = np.stack([-u1 * a1, -u2 * a2])
    goals = np.stack([u1 * (leg - a1), u2 * (leg - a2)])
    spec = Spec("crossing", seed, 2, 0, (("angle_deg", round(math.degrees(angle), 2)),
                                         ("leg_m", round(leg, 1)), ("offset_m", round(offset, 1)),
                                         ("depart2_s", round(depart, 2))))
    return spec, _scenario(starts, goals, Obstacles.none(), np.array([0.0, depart]))


def head_on(seed: int) -> tuple[Spec, Scenario]:
    """Two UAVs on reciprocal courses with a lateral offset of 0-10 m (a quarter exactly 0)."""
    rng = _rng("head-on", seed)
    leg = float(rng.uniform(300.0, 600.0))
    lateral = 0.0 if rng.uniform() < 0.25 else float(rng.uniform(0.0, 10.0))
    heading = float(rng.uniform(0.0, 2 * math.pi))
    depart = float(rng.choice([0.0, 0.0, rng.uniform(0.0, 5.0)]))
    u = _unit(heading)
    side = np.array([-u[1], u[0]]) * lateral / 2
    starts = np.stack([-u * leg / 2 + side, u * leg / 2 - side])
    goals = np.stack([u * leg / 2 + side, -u * leg / 2 - side])
    spec = Spec("head-on", seed, 2, 0, (("leg_m", round(leg, 1)), ("lateral_m", round(lateral, 2)),
                                        ("depart2_s", round(depart, 2))))
    return spec, _scenario(starts, goals, Obstacles.none(), np.array([0.0, depart]))


def circle(seed: int, n_max: int = 50) -> tuple[Spec, Scenario]:
    """N = 4..n_max UAVs on a circle, each flying to its antipode (everyone meets in the middle)."""
    rng = _rng("circle", seed)
    n = int(rng.integers(4, n_max + 1))
    r_min = max(150.0, n * CIRCLE_ARC_M / (2 * math.pi))
    radius = float(rng.uniform(r_min, 1.3 * r_min))
    rot = float(rng.uniform(0.0, 2 * math.pi))
    # A small jitter of the angles (less than a fifth of the spacing) breaks exact symmetry
    # the way real launch positions do, without ever bringing two starts closer than 3/5 of it.
    jitter = rng.uniform(-0.2, 0.2, n) * (2 * math.pi / n)
    ang = rot + np.arange(n) * 2 * math.pi / n + jitter
    starts = radius * np.column_stack([np.cos(ang), np.sin(ang)])
    spec = Spec("circle", seed, n, 0, (("radius_m", round(radius, 1)),))
    return spec, _scenario(starts, -starts, Obstacles.none())


def _far_from(p: FloatArray, others: list[FloatArray], gap: float) -> bool:
    return all(float(np.hypot(*(p - q))) >= gap for q in others)


def dense(seed: int, cfg: PlannerConfig | None = None) -> tuple[Spec, Scenario]:
    """N UAVs and M circular obstacles in a square; starts and goals clear of every warning ring."""
    cfg = cfg or PlannerConfig()
    rng = _rng("dense", seed)
    band = cfg.obstacle_warning_band_m
    for _ in range(100):
        n = int(rng.integers(3, 21))
        m = int(rng.integers(2, 16))
        side = float(rng.uniform(600.0, 1000.0))
        centres: list[FloatArray] = []
        radii: list[float] = []
        for _ in range(MAX_TRIES):
            if len(centres) == m:
                break
            c = rng.uniform(0.0, side, 2)
            r = float(rng.uniform(10.0, 40.0))
            # Danger disks do not overlap (warning rings may): a cluster is still a hard case.
            if all(float(np.hypot(*(c - q))) >= r + rq + 5.0 for q, rq in zip(centres, radii,
                                                                               strict=True)):
                centres.append(c)
                radii.append(r)
        obs_c = np.array(centres).reshape(-1, 2)
        obs_r = np.array(radii)

        def clear(p: FloatArray, obs_c: FloatArray = obs_c, obs_r: FloatArray = obs_r) -> bool:
            return bool(np.all(np.hypot(*(obs_c - p).T) - obs_r > band))

        starts: list[FloatArray] = []
        goals: list[FloatArray] = []
        for _ in range(MAX_TRIES):
            if len(starts) == n:
                break
            s = rng.uniform(0.0, side, 2)
            g = rng.uniform(0.0, side, 2)
            if (float(np.hypot(*(g - s))) >= side / 3 and clear(s) and clear(g)
                    and _far_from(s, starts, MIN_GAP_M) and _far_from(g, goals, MIN_GAP_M)):
                starts.append(s)
                goals.append(g)
        if len(starts) == n and len(centres) == m:
            spec = Spec("dense", seed, n, m, (("side_m", round(side, 1)),))
            return spec, _scenario(np.array(starts), np.array(goals), Obstacles(obs_c, obs_r))
    raise RuntimeError(f"dense-{seed}: could not place the field")  # pragma: no cover


def _rot(p: FloatArray, ang: float, at: FloatArray) -> FloatArray:
    c, s = math.cos(ang), math.sin(ang)
    out: FloatArray = np.asarray(p) @ np.array([[c, s], [-s, c]]) + at
    return out


def pocket(seed: int) -> tuple[Spec, Scenario]:
    """A U-shaped pocket (overlapping circles, or one U polygon) between 1-3 UAVs and their goals.

    The open side faces the UAVs: flying straight at the goal leads into the pocket, the
    textbook local minimum of potential fields.
    """
    rng = _rng("pocket", seed)
    n = int(rng.integers(1, 4))
    width = float(rng.uniform(80.0, 160.0))  # inside of the U across
    depth = float(rng.uniform(60.0, 120.0))  # inside of the U along the axis
    heading = float(rng.uniform(0.0, 2 * math.pi))
    use_polygon = seed % 2 == 1
    back = float(rng.uniform(200.0, 300.0))  # starts this far before the mouth
    beyond = float(rng.uniform(150.0, 250.0))  # goals this far behind the back wall
    lateral = (np.arange(n) - (n - 1) / 2) * MIN_GAP_M
    at = np.zeros(2)
    obstacles = Obstacles.none()
    shapes = Shapes()
    wall = 0.0
    if use_polygon:
        wall = float(rng.uniform(15.0, 25.0))
        w2 = width / 2
        u = np.array([[0.0, -w2 - wall], [depth + wall, -w2 - wall], [depth + wall, w2 + wall],
                      [0.0, w2 + wall], [0.0, w2], [depth, w2], [depth, -w2], [0.0, -w2]])
        shapes = Shapes((_rot(u, heading, at),), None, ("u1",))
    else:
        r = float(rng.uniform(12.0, 25.0))
        wall = 2 * r
        step = 1.5 * r  # neighbouring disks overlap: no gap to slip through
        y = width / 2 + r
        side = np.arange(0.0, depth + step / 2, step)
        ends = np.arange(-y, y + step / 2, step)
        pts = np.concatenate([np.column_stack([side, np.full(side.size, y)]),
                              np.column_stack([side, np.full(side.size, -y)]),
                              np.column_stack([np.full(ends.size, depth + r), ends])])
        obstacles = Obstacles(_rot(pts, heading, at), np.full(pts.shape[0], r))
    starts = _rot(np.column_stack([np.full(n, -back), lateral]), heading, at)
    goals = _rot(np.column_stack([np.full(n, depth + wall + beyond), lateral]), heading, at)
    spec = Spec("pocket", seed, n, obstacles.m + len(shapes.polygons),
                (("width_m", round(width, 1)), ("depth_m", round(depth, 1)),
                 ("polygon", float(use_polygon))))
    return spec, _scenario(starts, goals, obstacles, shapes=shapes)


def _random_polygon(rng: np.random.Generator, at: FloatArray) -> FloatArray:
    """A rectangle, an L or a random convex polygon, 30-150 m across, rotated at random."""
    kind = int(rng.integers(0, 3))
    a = float(rng.uniform(40.0, 150.0))
    b = float(rng.uniform(20.0, 60.0))
    if kind == 0:
        v = np.array([[0.0, 0.0], [a, 0.0], [a, b], [0.0, b]]) - [a / 2, b / 2]
    elif kind == 1:
        c = float(rng.uniform(20.0, 0.8 * a))
        v = np.array([[0.0, 0.0], [a, 0.0], [a, b], [b, b], [b, c + b], [0.0, c + b]]) - [a / 2, a / 2]
    else:
        ang = np.sort(rng.uniform(0.0, 2 * math.pi, int(rng.integers(5, 9))))
        rad = rng.uniform(0.5, 1.0, ang.size) * a / 2
        v = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    return _rot(v, float(rng.uniform(0.0, 2 * math.pi)), at)


def _place_pairs(rng: np.random.Generator, n: int, side: float, ok: Callable[[FloatArray], bool],
                 offset: FloatArray | None = None) -> tuple[list[FloatArray], list[FloatArray]]:
    """n start/goal pairs in the square: clear (``ok``), apart, legs at least a third of the side."""
    base = np.zeros(2) if offset is None else offset
    starts: list[FloatArray] = []
    goals: list[FloatArray] = []
    for _ in range(MAX_TRIES):
        if len(starts) == n:
            break
        s = base + rng.uniform(0.0, side, 2)
        g = base + rng.uniform(0.0, side, 2)
        if (float(np.hypot(*(g - s))) >= side / 3 and ok(s) and ok(g)
                and _far_from(s, starts, MIN_GAP_M) and _far_from(g, goals, MIN_GAP_M)):
            starts.append(s)
            goals.append(g)
    return starts, goals


def polygons(seed: int, cfg: PlannerConfig | None = None) -> tuple[Spec, Scenario]:
    """3-12 UAVs among 3-10 polygons (rectangles, Ls, convex blobs) in a 600-1000 m square."""
    cfg = cfg or PlannerConfig()
    rng = _rng("polygons", seed)
    band = cfg.obstacle_warning_band_m
    for _ in range(100):
        n = int(rng.integers(3, 13))
        m = int(rng.integers(3, 11))
        side = float(rng.uniform(600.0, 1000.0))
        polys = tuple(_random_polygon(rng, rng.uniform(0.1 * side, 0.9 * side, 2)) for _ in range(m))
        shapes = Shapes(polys, None, tuple(f"p{k + 1}" for k in range(m)))
        index = ShapeIndex(shapes)

        def ok(p: FloatArray, index: ShapeIndex = index) -> bool:
            return bool(index.min_clearance(p[None])[0] > band)

        starts, goals = _place_pairs(rng, n, side, ok)
        if len(starts) == n:
            spec = Spec("polygons", seed, n, m, (("side_m", round(side, 1)),))
            return spec, _scenario(np.array(starts), np.array(goals), Obstacles.none(), shapes=shapes)
    raise RuntimeError(f"polygons-{seed}: could not place the field")  # pragma: no cover


def fenced(seed: int, cfg: PlannerConfig | None = None) -> tuple[Spec, Scenario]:
    """3-10 UAVs inside a fence (circle, rectangle or L) with circles and polygon exclusions."""
    cfg = cfg or PlannerConfig()
    rng = _rng("fenced", seed)
    band = cfg.obstacle_warning_band_m
    kind = seed % 3
    for _ in range(100):
        n = int(rng.integers(3, 11))
        size = float(rng.uniform(700.0, 1000.0))
        if kind == 0:
            fence = Fence(center=np.full(2, size / 2), radius_m=size / 2)
        elif kind == 1:
            fence = Fence(vertices=np.array([[0.0, 0.0], [size, 0.0], [size, size], [0.0, size]]))
        else:  # an L: the straight line between its arms leaves the fence
            h = size / 2
            fence = Fence(vertices=np.array([[0.0, 0.0], [size, 0.0], [size, h], [h, h],
                                             [h, size], [0.0, size]]))
        m = int(rng.integers(2, 8))
        centres = rng.uniform(0.15 * size, 0.85 * size, (m, 2))
        radii = rng.uniform(10.0, 35.0, m)
        k = int(rng.integers(1, 4))
        polys = tuple(_random_polygon(rng, rng.uniform(0.15 * size, 0.85 * size, 2)) for _ in range(k))
        shapes = Shapes(polys, fence, tuple(f"x{j + 1}" for j in range(k)))
        index = ShapeIndex(shapes)

        def ok(p: FloatArray, index: ShapeIndex = index, centres: FloatArray = centres,
               radii: FloatArray = radii) -> bool:
            return bool(index.min_clearance(p[None])[0] > band
                        and np.all(np.hypot(*(centres - p).T) - radii > band))

        starts, goals = _place_pairs(rng, n, size, ok)
        if len(starts) == n:
            spec = Spec("fenced", seed, n, m + k, (("size_m", round(size, 1)), ("fence", float(kind))))
            return spec, _scenario(np.array(starts), np.array(goals), Obstacles(centres, radii),
                                   shapes=shapes)
    raise RuntimeError(f"fenced-{seed}: could not place the field")  # pragma: no cover


CROWD_SPACING_M = (40.0, 55.0)  # goal grid spacing (a quarter of the seeds exactly 40 m)


def crowded(seed: int) -> tuple[Spec, Scenario]:
    """8-12 UAVs from a ring onto a grid of goals 40-55 m apart (goals assigned at random)."""
    rng = _rng("crowded", seed)
    n = int(rng.integers(8, 13))
    spacing = CROWD_SPACING_M[0] if rng.uniform() < 0.25 else float(rng.uniform(*CROWD_SPACING_M))
    cols = math.ceil(math.sqrt(n))
    cells = np.array([(c, r) for r in range(cols) for c in range(cols)][:n], dtype=np.float64)
    grid = (cells - cells.mean(axis=0)) * spacing
    radius = float(rng.uniform(300.0, 400.0))
    ang = float(rng.uniform(0.0, 2 * math.pi)) + np.arange(n) * 2 * math.pi / n
    starts = radius * np.column_stack([np.cos(ang), np.sin(ang)])
    goals = grid[rng.permutation(n)]
    spec = Spec("crowded", seed, n, 0, (("spacing_m", round(spacing, 1)), ("ring_m", round(radius, 1))))
    return spec, _scenario(starts, goals, Obstacles.none())


def crowded_grid(seed: int, spacing_m: float) -> Scenario:
    """The crowded scenario of ``seed`` with its goal grid re-spaced to ``spacing_m`` (the suite's 40 m)."""
    spec, sc = crowded(seed)
    g = sc.goals[:, :2]
    grid = (g - g.mean(axis=0)) / float(dict(spec.params)["spacing_m"]) * spacing_m
    return dataclasses.replace(sc, goals=np.column_stack([grid, sc.goals[:, 2]]))


def row_swap(spacing_m: float = 40.0) -> Scenario:
    """Two UAVs swapping goals one spacing apart along a grid's row; six others hold on theirs.

    The swappers come in from 300 m out on either side, so they meet head-on between the
    goals, in a corridor whose sides are settled UAVs one spacing away (crowded 32's lock).
    """
    s = spacing_m
    held = [(0.0, s), (s, s), (0.0, -s), (s, -s), (-s, 0.0), (2 * s, 0.0)]
    starts = np.array([*held, (-300.0, 3.0), (s + 300.0, -3.0)])
    goals = np.array([*held, (s, 0.0), (0.0, 0.0)])
    return _scenario(starts, goals, Obstacles.none())


def traffic(seed: int) -> tuple[Spec, Scenario]:
    """2-6 UAVs crossing a 600-1000 m square; 1-2 aircraft at 50-70 m/s cross it too.

    Each aircraft crosses the square's centre from a random direction, heard 60-90 s before
    it reaches the square (while UAVs are still on their legs or holding at their goals,
    which are inside the square too); a third of the seeds fly it
    150-300 m above the swarm (no manoeuvre needed), the rest at the swarm's altitude.
    """
    rng = _rng("traffic", seed)
    for _ in range(100):
        n = int(rng.integers(2, 7))
        side = float(rng.uniform(600.0, 1000.0))
        starts, goals = _place_pairs(rng, n, side, lambda p: True)
        if len(starts) == n:
            break
    else:  # pragma: no cover
        raise RuntimeError(f"traffic-{seed}: could not place the field")
    k = int(rng.integers(1, 3))
    safe = seed % 3 == 2
    centre = np.full(2, side / 2)
    icao, pos, vel = [], [], []
    for j in range(k):
        speed = float(rng.uniform(*AIRCRAFT_SPEED_MPS))
        course = float(rng.uniform(0.0, 2 * math.pi))
        meet = float(rng.uniform(*AIRCRAFT_LEAD_S)) + side / math.sqrt(2.0) / speed
        u = _unit(course)
        up = ALT_M + (float(rng.uniform(*AIRCRAFT_SAFE_ABOVE_M)) if safe else 0.0)
        p0 = centre - u * speed * meet + rng.uniform(-100.0, 100.0, 2)
        icao.append(0xC00000 + j)
        pos.append([p0[0], p0[1], up])
        vel.append([u[0] * speed, u[1] * speed, 0.0])
    sc = _scenario(np.array(starts), np.array(goals), Obstacles.none())
    sc = dataclasses.replace(sc, traffic_icao=np.array(icao, dtype=np.int64),
                             traffic_starts=np.array(pos), traffic_vel=np.array(vel),
                             traffic_callsigns=tuple(f"T{j}" for j in range(k)))
    spec = Spec("traffic", seed, n, 0, (("side_m", round(side, 1)), ("aircraft", float(k)),
                                        ("safe_height", float(safe))))
    return spec, sc


def layered(seed: int) -> tuple[Spec, Scenario]:
    """4-12 UAVs in two layers 60 m apart: one crosses a square east-west, the other north-south.

    Each layer's UAVs fly parallel lanes; the lanes of the two layers cross over one another,
    so a planar planner sees head-on crossings everywhere and a layered one none.
    """
    rng = _rng("layered", seed)
    per = int(rng.integers(2, 7))
    side = float(rng.uniform(400.0, 800.0))
    lanes = np.linspace(-0.3, 0.3, per) * side + rng.uniform(-10.0, 10.0, per)
    heading = float(rng.uniform(0.0, 2 * math.pi))
    u, v = _unit(heading), _unit(heading + math.pi / 2)
    starts = [-u * side / 2 + v * w for w in lanes] + [-v * side / 2 + u * w for w in lanes]
    goals = [u * side / 2 + v * w for w in lanes] + [v * side / 2 + u * w for w in lanes]
    alts = np.concatenate([np.full(per, ALT_M), np.full(per, ALT_M + LAYER_GAP_M)])
    spec = Spec("layered", seed, 2 * per, 0, (("side_m", round(side, 1)),
                                              ("layer_gap_m", LAYER_GAP_M)))
    return spec, _scenario(np.array(starts), np.array(goals), Obstacles.none(), alts=alts)


def make(family: str, seed: int, *, circle_max_n: int = 50) -> Case:
    """Build scenario ``family``-``seed`` with its time limit (3x the longest straight leg + 60 s)."""
    if family == "crossing":
        spec, sc = crossing(seed)
    elif family == "head-on":
        spec, sc = head_on(seed)
    elif family == "circle":
        spec, sc = circle(seed, circle_max_n)
    elif family == "dense":
        spec, sc = dense(seed)
    elif family == "pocket":
        spec, sc = pocket(seed)
    elif family == "polygons":
        spec, sc = polygons(seed)
    elif family == "fenced":
        spec, sc = fenced(seed)
    elif family == "crowded":
        spec, sc = crowded(seed)
    elif family == "traffic":
        spec, sc = traffic(seed)
    elif family == "layered":
        spec, sc = layered(seed)
    else:
        raise ValueError(f"unknown family {family!r}; expected one of {', '.join(FAMILIES)}")
    cfg = PlannerConfig()
    leg = float(np.max(np.hypot(*(sc.goals[:, :2] - sc.starts[:, :2]).T)))
    limit = 3.0 * leg / cfg.max_speed_mps + 60.0 + float(sc.depart_s.max(initial=0.0))
    return Case(spec, sc, round(limit, 1))


def suite(quick: bool, per_family: int | None = None) -> list[tuple[str, int, int]]:
    """(family, seed, circle_max_n) of a run; ``per_family`` caps each family (tests)."""
    counts = QUICK_COUNTS if quick else FULL_COUNTS
    n_max = QUICK_CIRCLE_MAX_N if quick else 50
    out: list[tuple[str, int, int]] = []
    for fam in FAMILIES:
        k = counts[fam] if per_family is None else min(per_family, counts[fam])
        out.extend((fam, seed, n_max) for seed in range(k))
    return out
