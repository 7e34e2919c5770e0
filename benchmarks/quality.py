"""Avoidance quality: every variant on exactly the same scenarios, metrics per variant and family."""

from __future__ import annotations

import math
import multiprocessing
import statistics
import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from benchmarks import orca
from benchmarks.progress import track
from benchmarks.scenarios import FAMILIES, make
from companion.config import PlannerConfig
from companion.report import Tracks
from companion.simulate import VARIANTS, apply_variant, simulate_scenario

STEP_S = 0.05  # kinematic step: two per 10 Hz planner tick (the sim default 0.02 costs 30 % more)
STALL_WINDOW_S = 20.0  # W: a stall is a window this long (a yield detour is shorter) ...
STALL_PROGRESS_M = 10.0  # ... in which the distance to goal shrank by less than X (200 possible)

Task = tuple[str, int, int, str]  # family, seed, circle_max_n, variant


def all_variants() -> tuple[str, ...]:
    """The APF variants, plus ``orca`` when pyrvo is installed."""
    return (*VARIANTS, "orca") if orca.available() else VARIANTS


def stalls(tracks: Tracks, cfg: PlannerConfig, depart_s: np.ndarray[Any, Any]) -> int:
    """Vehicles with a local-minimum stall: some W-second window, departed and not arrived at its
    end, over which the distance to goal shrank by less than X metres."""
    t = tracks.t
    if t.size < 2 or t[-1] - t[0] < STALL_WINDOW_S:
        return 0
    d = np.hypot(*(tracks.pos[:, :, :2] - tracks.goals[None, :, :2]).transpose(2, 0, 1))
    lag = int(np.searchsorted(t, t[0] + STALL_WINDOW_S))
    d0, d1 = d[:-lag], d[lag:]
    t0 = t[:-lag]
    # Not arrived at the end of the window: beyond the report's "reached" distance.
    open_ = d1 > 2.0 * cfg.arrival_tolerance_m
    departed = t0[:, None] >= depart_s[None, :]
    stalled = open_ & departed & (d0 - d1 < STALL_PROGRESS_M)
    return int(np.count_nonzero(stalled.any(axis=0)))


def run_one(task: Task) -> dict[str, Any]:
    """Fly one (scenario, variant) and return its flat record of metrics."""
    family, seed, n_max, variant = task
    case = make(family, seed, circle_max_n=n_max)
    base = PlannerConfig()
    t0 = time.perf_counter()
    if variant == "orca":
        tracks, report = orca.simulate_orca(case.scenario, base, case.time_limit_s, STEP_S)
    else:
        res = simulate_scenario(case.scenario, apply_variant(base, variant), case.time_limit_s, STEP_S)
        tracks, report = res.tracks, res.report
    wall = time.perf_counter() - t0
    s = report["system"]
    veh = report["vehicles"]
    return {
        "family": family,
        "seed": seed,
        "variant": variant,
        "n": case.spec.n,
        "m": case.spec.m,
        "params": dict(case.spec.params),
        "circle_max_n": n_max,
        "time_limit_s": case.time_limit_s,
        "all_reached": bool(s["all_reached"]),
        "danger_entries": int(s["danger_entries"]),
        "danger_entries_uav": int(s["danger_entries_uav"]),
        "danger_entries_obstacle": int(s["danger_entries_obstacle"]),
        "danger_entries_traffic": int(s.get("danger_entries_traffic", 0)),
        "min_traffic_distance_m": s.get("min_traffic_distance_m"),
        "min_separation_m": s["min_separation_m"],
        "min_obstacle_clearance_m": s["min_obstacle_clearance_m"],
        "path_ratio": [v["path_length_m"] / max(v["straight_line_m"], 1e-9) for v in veh],
        "turn_total_rad": float(s["turn_total_rad"]),
        "energy": float(s["energy"]),
        "straight_line_m": float(sum(v["straight_line_m"] for v in veh)),
        "time_to_goal_s": [v["time_to_goal_s"] for v in veh if v["time_to_goal_s"] is not None],
        "stalls": stalls(tracks, base, case.scenario.depart_s),
        "wall_s": round(wall, 3),
    }


def _cost(task: Task) -> float:
    # Largest first, so that two workers finish together (circles dominate the run).
    family, seed, n_max, _ = task
    return float(make(family, seed, circle_max_n=n_max).spec.n ** 1.5)


def run_tasks(tasks: Sequence[Task], workers: int = 2, *, desc: str = "quality") -> list[dict[str, Any]]:
    """Run every task, in ``workers`` processes (1: in-process), ordered as given; progress on stderr."""
    order = sorted(range(len(tasks)), key=lambda i: -_cost(tasks[i]))
    ordered = [tasks[i] for i in order]
    if workers <= 1:
        out = [run_one(t) for t in track(ordered, desc, unit="scenario runs")]
    else:
        # Fork keeps start-up cheap; the workers only compute and return plain dicts. imap
        # (not map) hands each result back as it is ready, in order, so the progress ticks.
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(workers) as pool:
            out = list(track(pool.imap(run_one, ordered, chunksize=1), desc,
                             total=len(ordered), unit="scenario runs"))
    result: list[dict[str, Any]] = [{}] * len(tasks)
    for i, rec in zip(order, out, strict=True):
        result[i] = rec
    return result


def _median(xs: Iterable[float]) -> float | None:
    v = [x for x in xs if x is not None and math.isfinite(x)]
    return round(statistics.median(v), 4) if v else None


def summarise(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate a set of records (one variant, one or all families) into the table's figures."""
    n = len(records)
    seps = [r["min_separation_m"] for r in records if r["min_separation_m"] is not None]
    clear = [r["min_obstacle_clearance_m"] for r in records if r["min_obstacle_clearance_m"] is not None]
    straight = sum(r["straight_line_m"] for r in records)
    air = [r["min_traffic_distance_m"] for r in records if r.get("min_traffic_distance_m") is not None]
    return {
        "scenarios": n,
        "success_rate": round(sum(r["all_reached"] for r in records) / n, 4) if n else None,
        "danger_entries": int(sum(r["danger_entries"] for r in records)),
        "scenarios_with_entries": int(sum(r["danger_entries"] > 0 for r in records)),
        "median_path_ratio": _median(x for r in records for x in r["path_ratio"]),
        # The paper's energy (path + w * turn), summed, per metre of straight line flown.
        "energy": round(sum(r["energy"] for r in records) / straight, 4) if straight else None,
        "energy_total": round(sum(r["energy"] for r in records), 1),
        "turn_total_rad": round(sum(r["turn_total_rad"] for r in records), 2),
        "median_time_to_goal_s": _median(x for r in records for x in r["time_to_goal_s"]),
        "stalls": int(sum(r["stalls"] for r in records)),
        "min_separation_m": round(min(seps), 3) if seps else None,
        "median_min_separation_m": _median(seps),
        "min_obstacle_clearance_m": round(min(clear), 3) if clear else None,
        "danger_entries_traffic": int(sum(r.get("danger_entries_traffic", 0) for r in records)),
        "min_traffic_distance_m": round(min(air), 3) if air else None,
    }


def aggregate(records: Sequence[dict[str, Any]], variants: Sequence[str]) -> dict[str, Any]:
    """``quality``: per variant the overall figures plus ``by_family`` figures."""
    out: dict[str, Any] = {}
    for v in variants:
        rv = [r for r in records if r["variant"] == v]
        entry = summarise(rv)
        entry["by_family"] = {
            f: summarise([r for r in rv if r["family"] == f]) for f in FAMILIES
            if any(r["family"] == f for r in rv)
        }
        entry["separation_samples_m"] = [r["min_separation_m"] for r in rv
                                         if r["min_separation_m"] is not None]
        entry["failures"] = [
            {k: r[k] for k in ("family", "seed", "circle_max_n", "n", "m", "params", "all_reached",
                               "danger_entries", "min_separation_m", "min_obstacle_clearance_m")}
            for r in rv if r["danger_entries"] > 0 or not r["all_reached"]
        ]
        out[v] = entry
    return out
