"""How robust a success is: every scenario flown again with its starts moved by a micrometre.

A swarm converging on a grid of goals is a chaotic system: a change in the last bits of one
setpoint (another numpy build, a reordered sum, a rounding-level refactor) can turn an
arrival into a lock where two UAVs never settle. One flight per seed measures one sample of
that; this flies each seed ``--repeats`` times, the first as built and the others with every
start moved by a normal offset of ``--offset-m`` (1e-6 m: far below any sensor, far above
the last bit), and prints per family the runs that did not finish, which seeds they were,
the danger entries, the median path / straight and time to goal. ``crowded-40m`` is the
suite's 40 m goal grid (tests/test_simulate_geometry.py): the crowded seeds 0-5 with the
goals moved 40 m apart, 240 s to settle.

Run: ``.venv/bin/python -m benchmarks.perturb [--families crowded,crowded-40m] [--repeats 4]``
``[--seeds N] [--first-seed S] [--offset-m 1e-6] [--workers 2]``
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import statistics
import sys
from dataclasses import dataclass

import numpy as np

from benchmarks.progress import Progress
from benchmarks.quality import STEP_S
from benchmarks.scenarios import FAMILIES, FULL_COUNTS, crowded_grid, make
from companion.config import PlannerConfig
from companion.scenario import Scenario
from companion.simulate import simulate_scenario

GRID_FAMILY = "crowded-40m"
GRID_SPACING_M = 40.0  # the suite's hardest goal spacing: r_u = 15 m, tight distance 30 m
GRID_SEEDS = 6
GRID_LIMIT_S = 240.0
CIRCLE_MAX_N = 50  # as the full run

Run = tuple[str, int, int, float]  # family, seed, repeat (0: as built), offset (m)


@dataclass(frozen=True)
class Flight:
    """What one flight of a run showed."""

    family: str
    seed: int
    repeat: int
    all_reached: bool
    danger_entries: int
    path_ratio: list[float]  # per vehicle: path / straight line
    time_to_goal_s: list[float]  # per vehicle that arrived


def _scenario(family: str, seed: int) -> tuple[Scenario, float]:
    """The scenario of a family and seed, and the time it has to finish."""
    if family == GRID_FAMILY:
        return crowded_grid(seed, GRID_SPACING_M), GRID_LIMIT_S
    case = make(family, seed, circle_max_n=CIRCLE_MAX_N)
    return case.scenario, case.time_limit_s


def fly(run: Run) -> Flight:
    """One flight of the default planner: finished, danger entries, path ratios, times to goal."""
    family, seed, repeat, offset_m = run
    sc, limit_s = _scenario(family, seed)
    if repeat:
        rng = np.random.default_rng(repeat)
        sc = dataclasses.replace(sc, starts=sc.starts + rng.normal(size=sc.starts.shape) * offset_m)
    rep = simulate_scenario(sc, PlannerConfig(), limit_s, STEP_S).report
    v = rep["vehicles"]
    return Flight(family, seed, repeat, bool(rep["system"]["all_reached"]),
                  int(rep["system"]["danger_entries"]),
                  [x["path_length_m"] / x["straight_line_m"] for x in v if x["straight_line_m"] > 0.0],
                  [x["time_to_goal_s"] for x in v if x["time_to_goal_s"] is not None])


def runs(families: list[str], repeats: int, seeds: int | None, offset_m: float,
         first_seed: int = 0) -> list[Run]:
    """Every (family, seed, repeat) to fly, in that order.

    From ``first_seed`` on: the full run's seeds by default, seeds it never flies (held out
    from any tuning on it) with a ``first_seed`` at or beyond its count.
    """
    out: list[Run] = []
    for fam in families:
        count = GRID_SEEDS if fam == GRID_FAMILY else FULL_COUNTS[fam]
        if seeds is not None:
            count = seeds if first_seed else min(seeds, count)
        out.extend((fam, first_seed + s, k, offset_m) for s in range(count)
                   for k in range(repeats))
    return out


def table(records: list[Flight], families: list[str]) -> list[str]:
    """One line per family: runs not finished (seed/repeat), danger entries, medians."""
    lines = [f"{'family':<12} {'runs':>5} {'unfinished':>10} {'danger':>6} {'path':>7} "
             f"{'time s':>7}  unfinished (seed/repeat)"]
    for fam in families:
        rs = [r for r in records if r.family == fam]
        bad = [f"{r.seed}/{r.repeat}" for r in rs if not r.all_reached]
        paths = [p for r in rs for p in r.path_ratio]
        times = [t for r in rs for t in r.time_to_goal_s]
        lines.append(
            f"{fam:<12} {len(rs):>5} {len(bad):>10} {sum(r.danger_entries for r in rs):>6} "
            f"{statistics.median(paths) if paths else float('nan'):>7.3f} "
            f"{statistics.median(times) if times else float('nan'):>7.1f}  {' '.join(bad)}")
    return lines


def main(argv: list[str] | None = None) -> int:
    """Fly the runs and print the table; non-zero on an unknown family."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.perturb", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--families", default=f"crowded,{GRID_FAMILY}")
    ap.add_argument("--repeats", type=int, default=4, help="flights per seed (the first as built)")
    ap.add_argument("--seeds", type=int, default=None, help="at most this many seeds per family")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="the first seed (60 for circle: the 60 after the full run's)")
    ap.add_argument("--offset-m", type=float, default=1e-6, help="standard deviation of the start offsets")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    families = [f.strip() for f in args.families.split(",") if f.strip()]
    unknown = [f for f in families if f not in (*FAMILIES, GRID_FAMILY)]
    if unknown or args.repeats < 1:
        print(f"benchmarks.perturb: unknown families {unknown}; expected some of "
              f"{', '.join((*FAMILIES, GRID_FAMILY))}" if unknown else
              "benchmarks.perturb: --repeats must be at least 1", file=sys.stderr)
        return 2
    todo = runs(families, args.repeats, args.seeds, args.offset_m, args.first_seed)
    records: list[Flight] = []
    with Progress("perturb", len(todo), "flights") as prog:
        if args.workers <= 1:
            for r in todo:
                records.append(fly(r))
                prog.update()
        else:
            with multiprocessing.get_context("fork").Pool(args.workers) as pool:
                for rec in pool.imap(fly, todo, chunksize=1):
                    records.append(rec)
                    prog.update()
    print(f"default planner, {args.repeats} flights per seed (the first as built, the others "
          f"with starts moved by N(0, {args.offset_m:g} m))")
    for line in table(records, families):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
