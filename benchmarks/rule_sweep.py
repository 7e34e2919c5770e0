"""The sweeps behind five settings in docs/tuning.md: the overdue rule, the ADS-B look-ahead,
the traffic exit margin, the (opt-in) settling band and the give-way near the goals.

``--rule overdue``: the default variant on the full run's 60 circle swaps (``circle_max_n``
50) and 40 crowded grids, with the rule off, at its defaults, at other settings, and raised
near the goal too. ``--rule lookahead``: the default variant on the 40 ``traffic`` scenarios
at several ``[adsb] lookahead_s``. ``--rule traffic_exit``: the 40 ``traffic`` scenarios
with timed conflicts off and at several ``traffic_exit_margin_m``, then the same rows on two
blocks of 40 seeds the setting was not chosen on (40-79, 80-119). ``--rule settling_band``:
the 40 ``crowded`` grids at several ``settling_band_m`` (0: the band s everywhere), then the
same rows on the two held-out blocks (flown without ``goal_give_way``, the planner it was
measured on). ``--rule goal_give_way``: the 40 ``crowded`` grids with it off and at several
``goal_tight_margin_m``, then the same rows on the two held-out blocks. Each row prints the
scenarios not finished, the protection-volume entries, the closest aircraft, the median path
/ straight and time to goal, so the figures in docs/tuning.md come from here.

Run: ``.venv/bin/python -m benchmarks.rule_sweep``
``--rule overdue|lookahead|traffic_exit|settling_band|goal_give_way``
``[--seeds N] [--workers 2]``
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import statistics
import time
from typing import Any

from benchmarks.progress import Progress
from benchmarks.quality import STEP_S
from benchmarks.scenarios import FULL_COUNTS, make
from companion.apf import pairs as pairs_mod
from companion.config import PlannerConfig, TrafficConfig
from companion.simulate import simulate_scenario

CIRCLE_MAX_N = 50  # as the full run
# (label, planner overrides, raise overdue near the goal too)
OVERDUE_ROWS: tuple[tuple[str, dict[str, Any], bool], ...] = (
    ("off", {"overdue_after_s": 0.0}, False),
    ("default (30 s, 100 m)", {}, False),
    ("20 s", {"overdue_after_s": 20.0}, False),
    ("25 s", {"overdue_after_s": 25.0}, False),
    ("35 s", {"overdue_after_s": 35.0}, False),
    ("release 150 m", {"overdue_release_m": 150.0}, False),
    ("release 200 m", {"overdue_release_m": 200.0}, False),
    ("raised near the goal too", {}, True),
)
LOOKAHEAD_S = (30.0, 45.0, 60.0, 75.0, 90.0, 120.0)
EXIT_ROWS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("timed off", {"traffic_timed": False}),
    ("margin 30 m", {"traffic_exit_margin_m": 30.0}),
    ("default (margin 40 m)", {}),
    ("margin 50 m", {"traffic_exit_margin_m": 50.0}),
)
# Measured on the planner before goal_give_way (docs/tuning.md), so flown without it.
_BEFORE = {"goal_give_way": False}
SETTLING_ROWS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("off: band s, 100 m", _BEFORE),
    ("30 m", {**_BEFORE, "settling_band_m": 30.0}),
    ("40 m", {**_BEFORE, "settling_band_m": 40.0}),
    ("50 m (= t)", {**_BEFORE, "settling_band_m": 50.0}),
    ("60 m", {**_BEFORE, "settling_band_m": 60.0}),
)
GOAL_GIVE_WAY_ROWS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("off", {"goal_give_way": False}),
    ("margin 0 m", {"goal_tight_margin_m": 0.0}),
    ("default (margin 5 m)", {}),
    ("margin 10 m", {"goal_tight_margin_m": 10.0}),
)
# The traffic_exit and settling_band rows again on two blocks of seeds not chosen on.
HELD_OUT_FIRST_SEEDS = (40, 80)

Task = tuple[str, int, dict[str, Any], bool, float]  # family, seed, overrides, near, lookahead


def _run(task: Task) -> dict[str, Any]:
    family, seed, over, near, lookahead = task
    if near:  # the forked worker's own copy of the module whose overdue rule reads it
        pairs_mod.OVERDUE_GOAL_RADII = 0.0
    case = make(family, seed, circle_max_n=CIRCLE_MAX_N)
    res = simulate_scenario(case.scenario, dataclasses.replace(PlannerConfig(), **over),
                            case.time_limit_s, STEP_S, adsb=TrafficConfig(lookahead_s=lookahead))
    s = res.report["system"]
    veh = res.report["vehicles"]
    return {"family": family, "seed": seed, "reached": bool(s["all_reached"]),
            "path": [v["path_length_m"] / max(v["straight_line_m"], 1e-9) for v in veh],
            "ttg": [v["time_to_goal_s"] for v in veh if v["time_to_goal_s"] is not None],
            "traffic_entries": int(s.get("danger_entries_traffic", 0)),
            "danger": int(s["danger_entries"]),
            "min_traffic_m": s.get("min_traffic_distance_m")}


def _rows(rule: str, seeds: int | None) -> list[tuple[str, list[Task]]]:
    def n(family: str) -> int:
        return FULL_COUNTS[family] if seeds is None else min(seeds, FULL_COUNTS[family])

    base = TrafficConfig().lookahead_s
    if rule == "overdue":
        return [(label, [(f, k, over, near, base) for f in ("circle", "crowded")
                         for k in range(n(f))]) for label, over, near in OVERDUE_ROWS]
    if rule in ("traffic_exit", "settling_band", "goal_give_way"):
        family, settings = {"traffic_exit": ("traffic", EXIT_ROWS),
                            "settling_band": ("crowded", SETTLING_ROWS),
                            "goal_give_way": ("crowded", GOAL_GIVE_WAY_ROWS)}[rule]
        seeds_of = (("", range(n(family))),
                    *((f" (held out, {k0}-{k0 + n(family) - 1})", range(k0, k0 + n(family)))
                      for k0 in HELD_OUT_FIRST_SEEDS))
        return [(f"{label}{tag}", [(family, k, over, False, base) for k in ks])
                for tag, ks in seeds_of for label, over in settings]
    return [(f"lookahead {t:g} s", [("traffic", k, {}, False, t) for k in range(n("traffic"))])
            for t in LOOKAHEAD_S]


def _median(xs: list[float]) -> str:
    return f"{statistics.median(xs):.3f}" if xs else "-"


def main(argv: list[str] | None = None) -> int:
    """Print one Markdown row per setting."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rule", choices=("overdue", "lookahead", "traffic_exit", "settling_band",
                                       "goal_give_way"), required=True)
    ap.add_argument("--seeds", type=int, default=None, help="cap seeds per family (default: the full run's)")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    print("| setting | not finished | danger entries | traffic entries | closest aircraft m "
          "| median path / straight | median time to goal s | wall s |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    ctx = multiprocessing.get_context("fork")  # each worker patches only its own module copy
    rows = _rows(a.rule, a.seeds)
    # One progress over every row's scenario runs (stderr); the rows still print to stdout.
    with Progress(f"rule_sweep {a.rule}", sum(len(t) for _, t in rows), "scenario runs") as p:
        for label, tasks in rows:
            t0 = time.perf_counter()
            out = []
            with ctx.Pool(a.workers) as pool:
                # imap: results in task order as they finish, so the progress ticks.
                for r in pool.imap(_run, tasks, chunksize=1):
                    out.append(r)
                    p.update()
            failed = [f"{r['family']} {r['seed']}" for r in out if not r["reached"]]
            closest = [r["min_traffic_m"] for r in out if r["min_traffic_m"] is not None]
            traffic = sum(r["traffic_entries"] for r in out)
            # The report's danger entries include the traffic ones: shown apart here.
            p.write(f"| {label} | {len(failed)}: {', '.join(failed) or '-'} | "
                    f"{sum(r['danger'] for r in out) - traffic} | {traffic} | "
                    f"{f'{min(closest):.1f}' if closest else '-'} | "
                    f"{_median([x for r in out for x in r['path']])} | "
                    f"{_median([x for r in out for x in r['ttg']])} | {time.perf_counter() - t0:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
