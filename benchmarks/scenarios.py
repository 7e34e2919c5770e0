"""Seeded benchmark scenarios: crossing pairs, head-on pairs, circle swaps and random dense fields.

Every scenario is a pure function of (family, seed): ``make(Spec)`` rebuilds it anywhere, so a
failing case is reproduced from the two numbers printed in the results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import PlannerConfig
from companion.planner import Obstacles
from companion.scenario import DEFAULT_HOME, Scenario

FloatArray = NDArray[np.float64]

FAMILIES = ("crossing", "head-on", "circle", "dense")
ALT_M = 20.0
MIN_GAP_M = 50.0  # starts (and goals) at least this far apart: well outside r_u = 15 m
CIRCLE_ARC_M = 50.0  # neighbouring circle-swap starts at least this far apart along the circle
MAX_TRIES = 2000  # rejection sampling attempts per point before the field is re-drawn

# Counts per family of the two runs; the full run has at least 500 scenarios (the issue).
FULL_COUNTS = {"crossing": 150, "head-on": 130, "circle": 60, "dense": 180}
QUICK_COUNTS = {"crossing": 8, "head-on": 8, "circle": 4, "dense": 8}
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
              depart: FloatArray | None = None) -> Scenario:
    n = starts.shape[0]
    s3 = np.column_stack([starts, np.full(n, ALT_M)])
    g3 = np.column_stack([goals, np.full(n, ALT_M)])
    return Scenario(
        origin=DEFAULT_HOME,
        ids=np.arange(1, n + 1, dtype=np.int64),
        starts=s3,
        goals=g3,
        obstacles=obstacles,
        obstacle_names=tuple(f"o{k + 1}" for k in range(obstacles.m)),
        depart_s=np.zeros(n) if depart is None else depart,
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
