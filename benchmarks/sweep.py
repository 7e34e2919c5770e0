"""One-at-a-time sweep of the planner's gains and ranges: safety and energy against each value.

Every configuration flies the same scenarios (the first seeds of each family) and is judged
with the *default* r_u = 15 m and energy weight, so a larger planner danger radius is not
rewarded for redefining what counts as a danger entry.

Run: ``.venv/bin/python -m benchmarks.sweep [--per-family 4] [--out bench-out]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import sys
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.progress import track
from benchmarks.quality import STEP_S
from benchmarks.scenarios import FAMILIES, make
from companion.config import PlannerConfig
from companion.report import compute_report
from companion.simulate import simulate_scenario

# Parameter -> values tried (the default is always among them).
SWEEP: dict[str, tuple[float, ...]] = {
    "attraction_gain_per_s": (0.1, 0.2, 0.4),
    "uav_repulsion_gain_m2ps": (10.0, 30.0, 100.0, 300.0),
    "obstacle_repulsion_gain_m4ps": (5000.0, 20000.0, 80000.0, 320000.0),
    "danger_radius_m": (10.0, 15.0, 20.0, 25.0),
    "warning_band_m": (50.0, 100.0, 150.0),
    "obstacle_warning_band_m": (25.0, 50.0, 100.0),
    "max_turn_deg": (15.0, 30.0, 60.0, 90.0),
    "min_speed_mps": (0.0, 2.5, 5.0, 7.5),
    "max_speed_mps": (6.0, 8.0, 10.0, 12.0),
}
CIRCLE_MAX_N = 12  # circles up to 12 UAVs keep the sweep to a few minutes on 2 cores

Task = tuple[str, float, str, int]  # parameter, value, family, seed


def _run(task: Task) -> dict[str, Any]:
    param, value, family, seed = task
    base = PlannerConfig()
    overrides: dict[str, Any] = {param: value}
    cfg = dataclasses.replace(base, **overrides)
    case = make(family, seed, circle_max_n=CIRCLE_MAX_N)
    res = simulate_scenario(case.scenario, cfg, case.time_limit_s, STEP_S)
    # Judged with the default config: the same r_u and energy weight for every row.
    rep = compute_report(res.tracks, base, case.scenario.obstacles)
    s = rep["system"]
    straight = sum(v["straight_line_m"] for v in rep["vehicles"])
    return {"param": param, "value": value, "family": family, "seed": seed,
            "all_reached": bool(s["all_reached"]), "danger_entries": int(s["danger_entries"]),
            "min_separation_m": s["min_separation_m"],
            "min_obstacle_clearance_m": s["min_obstacle_clearance_m"],
            "energy": float(s["energy"]), "straight_line_m": float(straight)}


def run(per_family: int, workers: int) -> dict[str, Any]:
    """Fly every (parameter, value) on ``per_family`` seeds of each family; aggregate per row."""
    seeds = [(f, s) for f in FAMILIES for s in range(per_family)]
    tasks = [(p, v, f, s) for p, vals in SWEEP.items() for v in vals for f, s in seeds]
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(workers) as pool:
        # imap hands results back in task order as they finish, so the progress (stderr) ticks.
        recs = list(track(pool.imap(_run, tasks, chunksize=1), "sweep", total=len(tasks),
                          unit="scenario runs"))
    rows: list[dict[str, Any]] = []
    defaults = dataclasses.asdict(PlannerConfig())
    for p, vals in SWEEP.items():
        for v in vals:
            rs = [r for r in recs if r["param"] == p and r["value"] == v]
            seps = [r["min_separation_m"] for r in rs if r["min_separation_m"] is not None]
            clr = [r["min_obstacle_clearance_m"] for r in rs if r["min_obstacle_clearance_m"] is not None]
            rows.append({
                "param": p, "value": v, "default": defaults[p] == v, "scenarios": len(rs),
                "success_rate": round(sum(r["all_reached"] for r in rs) / len(rs), 4),
                "danger_entries": sum(r["danger_entries"] for r in rs),
                "scenarios_with_entries": sum(r["danger_entries"] > 0 for r in rs),
                "energy": round(sum(r["energy"] for r in rs) / sum(r["straight_line_m"] for r in rs), 4),
                "min_separation_m": round(min(seps), 3) if seps else None,
                "min_obstacle_clearance_m": round(min(clr), 3) if clr else None,
            })
    return {"per_family": per_family, "circle_max_n": CIRCLE_MAX_N, "rows": rows}


def _f1(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def markdown(res: dict[str, Any]) -> str:
    """The sweep table, every figure from ``res``."""
    lines = [f"Sweep: {res['per_family']} seeds per family (circles up to {res['circle_max_n']} UAVs), "
             "one parameter changed at a time, judged with r_u = 15 m.", "",
             "| parameter | value | success rate | danger entries | scenarios with entries | "
             "energy / straight m | min separation m | min obstacle clearance m |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in res["rows"]:
        val = f"**{r['value']:g}** (default)" if r["default"] else f"{r['value']:g}"
        lines.append(f"| {r['param']} | {val} | {r['success_rate']:.3f} | {r['danger_entries']} | "
                     f"{r['scenarios_with_entries']} | {r['energy']:.3f} | "
                     f"{_f1(r['min_separation_m'])} | {_f1(r['min_obstacle_clearance_m'])} |")
    return "\n".join(lines) + "\n"


def plot(res: dict[str, Any], path: Path) -> None:
    """One panel per parameter: success rate and share of scenarios with entries; energy on the right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = list(SWEEP)
    fig, axes = plt.subplots(3, 3, figsize=(13, 10))
    for ax, p in zip(np.ravel(axes), params, strict=True):
        rs = [r for r in res["rows"] if r["param"] == p]
        x = [r["value"] for r in rs]
        ax.plot(x, [r["success_rate"] for r in rs], "o-", color="tab:green", label="success rate")
        ax.plot(x, [r["scenarios_with_entries"] / r["scenarios"] for r in rs], "s-", color="tab:red",
                label="share with danger entry")
        ax.set_ylim(-0.02, 1.02)
        d = [r["value"] for r in rs if r["default"]]
        if d:
            ax.axvline(d[0], color="grey", linestyle=":", linewidth=1)
        ax2 = ax.twinx()
        ax2.plot(x, [r["energy"] for r in rs], "^--", color="tab:blue", label="energy / straight m")
        ax2.tick_params(axis="y", colors="tab:blue")
        ax.set_title(p, fontsize=9)
        if p == params[0]:
            h1, l1 = ax.get_legend_handles_labels()
            h2, l2 = ax2.get_legend_handles_labels()
            ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower left")
    fig.suptitle("One-at-a-time sweep (dotted: default); energy on the right axis")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Run the sweep, write sweep-results.{json,md} and sweep.png, print the table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--per-family", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="bench-out")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = run(args.per_family, args.workers)
    (out / "sweep-results.json").write_text(json.dumps(res, indent=1) + "\n", encoding="utf-8")
    md = markdown(res)
    (out / "sweep-results.md").write_text(md, encoding="utf-8")
    plot(res, out / "sweep.png")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
