"""Planner tick time (median ms) for N vehicles with N obstacles, each with a handful of neighbours.

Run: ``.venv/bin/python -m benchmarks.bench_planner [--sizes 10,100,1000,5000] [--json]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time

import numpy as np

from companion.config import PlannerConfig
from companion.planner import FleetInput, Obstacles, Planner

NEIGHBOURS_TARGET = 4.0  # mean vehicles within one warning range of a vehicle
WARMUP_TICKS = 3


def make_fleet(n: int, seed: int = 1) -> tuple[FleetInput, Obstacles]:
    """N vehicles and N obstacles spread so each vehicle has about NEIGHBOURS_TARGET neighbours."""
    cfg = PlannerConfig()
    rng = np.random.default_rng(seed)
    reach = cfg.danger_radius_m + cfg.warning_band_m
    # Density so that the expected count in a disk of radius `reach` is NEIGHBOURS_TARGET.
    side = float(np.sqrt(n * np.pi * reach**2 / NEIGHBOURS_TARGET))
    pos = np.zeros((n, 3))
    pos[:, :2] = rng.uniform(0.0, side, (n, 2))
    pos[:, 2] = 20.0
    ang = rng.uniform(0.0, 2 * np.pi, n)
    vel = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], axis=-1) * 8.0
    goals = pos + np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], axis=-1) * 500.0
    obstacles = Obstacles(rng.uniform(0.0, side, (n, 2)), rng.uniform(5.0, 25.0, n))
    fleet = FleetInput(
        ids=np.arange(1, n + 1, dtype=np.int64),
        pos=pos,
        vel=vel,
        goals=goals,
        travelled_m=rng.uniform(0.0, 1000.0, n),
    )
    return fleet, obstacles


TICK_S = 0.1


def advance(fleet: FleetInput, k: int) -> FleetInput:
    """The fleet ``k`` ticks later, every vehicle flying on at its velocity.

    The planner reuses its neighbour search while nobody has moved far, so timing it on a
    frozen fleet would never pay for a search; the fleet moves as it would in flight.
    """
    return dataclasses.replace(fleet, pos=fleet.pos + fleet.vel * (k * TICK_S))


def time_planner_samples(n: int, ticks: int, cfg: PlannerConfig | None = None) -> list[float]:
    """Wall time of each Planner.step in milliseconds, warm-up ticks excluded."""
    fleet, obstacles = make_fleet(n)
    planner = Planner(cfg or PlannerConfig(), obstacles)
    samples = []
    for k in range(WARMUP_TICKS + ticks):
        moved = advance(fleet, k)
        t0 = time.perf_counter()
        planner.step(moved, TICK_S)
        dt = time.perf_counter() - t0
        if k >= WARMUP_TICKS:
            samples.append(dt * 1e3)
    return samples


def time_planner(n: int, ticks: int, cfg: PlannerConfig | None = None) -> float:
    """Median wall time of one Planner.step in milliseconds."""
    return statistics.median(time_planner_samples(n, ticks, cfg))


def main() -> None:
    """Print the median tick time per N."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="10,100,1000,5000")
    ap.add_argument("--ticks", type=int, default=50)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--without-safety", action="store_true",
                    help="safety_filter and predictive_repulsion off (what they cost)")
    ap.add_argument("--without-slide", action="store_true",
                    help="safety_slide off (what the filter's slide costs)")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    cfg = PlannerConfig()
    if args.without_safety:
        cfg = dataclasses.replace(cfg, safety_filter=False, predictive_repulsion=False)
    if args.without_slide:
        cfg = dataclasses.replace(cfg, safety_slide=False)
    samples = {str(n): time_planner_samples(n, args.ticks, cfg) for n in sizes}
    results = {n: round(statistics.median(s), 3) for n, s in samples.items()}
    if args.json:
        print(json.dumps({"planner_tick_ms": results,
                          "planner_tick_mean_ms": {n: round(statistics.fmean(s), 3)
                                                   for n, s in samples.items()}}))
        return
    print(f"planner tick over {args.ticks} ticks of a fleet flying at 8 m/s, one core "
          f"({platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"numpy {np.__version__})")
    print(f"{'N':>6} {'median ms':>10} {'mean ms':>10} {'max ms':>10}")
    for n, s in samples.items():
        print(f"{n:>6} {statistics.median(s):>10.3f} {statistics.fmean(s):>10.3f} {max(s):>10.3f}")


if __name__ == "__main__":
    main()
