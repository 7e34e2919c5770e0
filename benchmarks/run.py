"""The whole benchmark: quality of every variant, speed against ORCA, MAVLink codec; JSON, Markdown, PNG.

Run: ``./scripts/bench [--quick] [--out DIR]`` (or ``python -m benchmarks.run``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import orca, quality, speed
from benchmarks.progress import Progress, track
from benchmarks.scenarios import FAMILIES, suite

FULL_SIZES = [10, 100, 1000, 5000]
QUICK_SIZES = [10, 100, 1000]
TARGET_RATIO = 0.5  # the target: our tick <= 0.5 x ORCA's at N = 1000 and 5000
TARGET_SIZES = ("1000", "5000")
GUIDE_SIZES = (100, 1000)  # the guide's cost beside the tick is measured at these N


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
        "pyrvo": _version("pyrvo"),
        "pymavlink": _version("pymavlink"),
    }


def _version(dist: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def collect(quick: bool, *, workers: int = 2, per_family: int | None = None,
            sizes: list[int] | None = None, ticks: int = 30,
            families: tuple[str, ...] | None = None,
            variants: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Run the benchmark and return the results dict written to bench-results.json.

    ``families`` and ``variants`` (default: all, ``quality.all_variants()``) select what the
    quality stage flies; the variants keep the order of ``all_variants()`` whatever the order
    asked, so the tables' columns do not depend on how the command line was typed.
    """
    t0 = time.perf_counter()
    known = quality.all_variants()
    if variants is not None:
        unknown = [v for v in variants if v not in known]
        if unknown:
            raise ValueError(f"unknown variants {unknown}; expected some of {list(known)}")
        variants = tuple(v for v in known if v in variants)
    else:
        variants = known
    scenarios = [s for s in suite(quick, per_family) if families is None or s[0] in families]
    # ORCA has no notion of a non-cooperative aircraft: it is not flown on the traffic family.
    tasks = [(f, s, n_max, v) for (f, s, n_max) in scenarios for v in variants
             if not (v == "orca" and f in NO_ORCA_FAMILIES)]
    records = quality.run_tasks(tasks, workers)
    t_quality = time.perf_counter() - t0
    sizes = sizes if sizes is not None else (QUICK_SIZES if quick else FULL_SIZES)
    # One call per size, for a progress line per size (N = 5000 takes minutes): each size
    # builds and times its own fleets, so the figures are those of a single call over all.
    ours: dict[str, float] = {}
    theirs: dict[str, float | None] = {}
    for n in track(sizes, "speed", unit="sizes"):
        o, t = speed.tick_times([n], ticks)
        ours.update(o)
        theirs.update(t)
    ratio = {n: (round(ours[n] / o, 4) if o else None) for n, o in theirs.items()}
    guide = {str(n): speed.guide_times(n)
             for n in track([n for n in sizes if n in GUIDE_SIZES], "guide", unit="sizes")}
    with Progress("mavlink codec", 1, "run") as p:
        mav = speed.mavlink_throughput()
        p.update()
    return {
        "mode": "quick" if quick else "full",
        "machine": machine(),
        "settings": {
            "step_s": quality.STEP_S,
            "workers": workers,
            "stall_window_s": quality.STALL_WINDOW_S,
            "stall_progress_m": quality.STALL_PROGRESS_M,
            "orca": orca.OrcaParams().__dict__ if orca.available() else None,
            "speed_polygon_sides": speed.SPEED_POLYGON_SIDES,
        },
        "scenario_count": len(scenarios),
        "scenarios_per_family": {f: sum(1 for s in scenarios if s[0] == f) for f in FAMILIES
                                 if families is None or f in families},
        "variants": list(variants),
        "quality": quality.aggregate(records, variants),
        "planner_tick_ms": ours,
        "orca_step_ms": theirs,
        "tick_ratio": ratio,
        "guide_update": guide,
        "mavlink": mav,
        "wall_s": {"quality": round(t_quality, 1), "total": round(time.perf_counter() - t0, 1)},
    }


# -- Markdown ----------------------------------------------------------------------------------


NO_ORCA_FAMILIES = ("traffic",)


def fmt(x: Any, digits: int = 3) -> str:
    """A table cell: ``-`` for missing, numbers at ``digits`` decimals."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


QUALITY_COLUMNS = (
    ("success_rate", "success rate"),
    ("danger_entries", "danger entries"),
    ("scenarios_with_entries", "scenarios with entries"),
    ("median_path_ratio", "median path / straight"),
    ("energy", "energy / straight m"),
    ("median_time_to_goal_s", "median time to goal s"),
    ("stalls", "stalled vehicles"),
    ("min_separation_m", "min separation m"),
    ("median_min_separation_m", "median min separation m"),
    ("min_obstacle_clearance_m", "min obstacle clearance m"),
)


# The per-family tables, one column per variant, in this order (docs/benchmarks.md quotes them;
# new ones go at the end).
FAMILY_TABLES = (
    ("success_rate", "success rate"),
    ("danger_entries", "danger entries"),
    ("median_path_ratio", "median path / straight"),
    ("energy", "energy / straight m"),
    ("stalls", "stalled vehicles"),
    ("median_time_to_goal_s", "median time to goal s"),
)


def markdown(res: dict[str, Any]) -> str:
    """The tables of bench-results.md, every figure taken from ``res``."""
    q = res["quality"]
    variants = res["variants"]
    lines = [f"# Benchmark results ({res['mode']} run)", ""]
    m = res["machine"]
    lines += [f"Machine: {m['cpu']}, {m['cpus']} cpus, Python {m['python']}, numpy {m['numpy']}, "
              f"pyrvo {m['pyrvo'] or 'not installed'}, pymavlink {m['pymavlink']}.", "",
              f"{res['scenario_count']} scenarios ("
              + ", ".join(f"{f} {k}" for f, k in res["scenarios_per_family"].items())
              + f"), every variant on the same scenarios; kinematic step {res['settings']['step_s']} s; "
              f"wall time {res['wall_s']['total']} s.", ""]
    lines += ["## Quality, all families", ""]
    lines.append("| variant | scenarios | " + " | ".join(h for _, h in QUALITY_COLUMNS) + " |")
    lines.append("|---|---:|" + "---:|" * len(QUALITY_COLUMNS))
    for v in variants:
        e = q[v]
        lines.append(f"| {v} | {e['scenarios']} | "
                     + " | ".join(fmt(e[k]) for k, _ in QUALITY_COLUMNS) + " |")
    lines += ["", "## Quality per family", ""]
    for key, title in FAMILY_TABLES:
        lines.append(f"**{title}**")
        lines.append("")
        lines.append("| family | " + " | ".join(variants) + " | ORCA better than default |")
        lines.append("|---|" + "---:|" * len(variants) + "---|")
        for f in FAMILIES:
            cells = [fmt(q[v]["by_family"].get(f, {}).get(key)) for v in variants]
            lines.append(f"| {f} | " + " | ".join(cells) + f" | {_orca_better(q, f, key)} |")
        lines.append("")
    lines += ["## Manned traffic and altitude layers (3D danger: horizontal < r_u and vertical < "
              "the vertical band; traffic: inside 300 m / 100 m of an aircraft)", "",
              "| family | variant | success rate | danger entries | traffic entries | "
              "min traffic distance m | min separation m | median path / straight |",
              "|---|---|---:|---:|---:|---:|---:|---:|"]
    for f in ("traffic", "layered"):
        for v in variants:
            e = q[v]["by_family"].get(f)
            if not e:
                continue
            lines.append(f"| {f} | {v} | {fmt(e['success_rate'])} | {fmt(e['danger_entries'])} | "
                         f"{fmt(e.get('danger_entries_traffic'))} | "
                         f"{fmt(e.get('min_traffic_distance_m'))} | {fmt(e['min_separation_m'])} | "
                         f"{fmt(e['median_path_ratio'])} |")
    lines.append("")
    lines += ["## Speed: planner tick against ORCA doStep (same positions, same run)", "",
              "| N | planner tick ms | ORCA doStep ms | ratio | target <= 0.5 |", "|---:|---:|---:|---:|---|"]
    for n, ms in res["planner_tick_ms"].items():
        r = res["tick_ratio"].get(n)
        target = ("met" if r <= TARGET_RATIO else "NOT met") if (r is not None and n in TARGET_SIZES) else "-"
        lines.append(f"| {n} | {fmt(ms)} | {fmt(res['orca_step_ms'].get(n))} | {fmt(r)} | {target} |")
    if res.get("guide_update"):
        lines += ["", "## Global guide beside the tick (Planner.update_guide, same fleets)", "",
                  "| N | first call ms | median ms | p99 ms | max ms | first route at tick | routes held |",
                  "|---:|---:|---:|---:|---:|---:|---:|"]
        for n, g in res["guide_update"].items():
            lines.append(f"| {n} | {fmt(g['first_call_ms'])} | {fmt(g['median_ms'])} | {fmt(g['p99_ms'])} | "
                         f"{fmt(g['max_ms'])} | {g['first_route_tick']} | {g['routes_held']} |")
    mv = res["mavlink"]
    lines += ["", "## MAVLink codec throughput (messages/s)", "",
              "| | pymavlink | ours | overhead ratio |", "|---|---:|---:|---:|",
              f"| decode GLOBAL_POSITION_INT | {fmt(mv['pymavlink_decode_msgs_per_s'], 0)} | "
              f"{fmt(mv['ours_decode_msgs_per_s'], 0)} | {fmt(mv['decode_overhead_ratio'])} |",
              f"| encode SET_POSITION_TARGET_LOCAL_NED | {fmt(mv['pymavlink_encode_msgs_per_s'], 0)} | "
              f"{fmt(mv['ours_encode_msgs_per_s'], 0)} | {fmt(mv['encode_overhead_ratio'])} |", ""]
    if "default" in q and q["default"]["failures"]:
        lines += ["## Default variant: scenarios with a danger entry or a vehicle not arrived", "",
                  "| family | seed | circle_max_n | N | M | danger entries | all reached | min sep m "
                  "| min clearance m | parameters |",
                  "|---|---:|---:|---:|---:|---:|---|---:|---:|---|"]
        for fl in q["default"]["failures"]:
            lines.append(f"| {fl['family']} | {fl['seed']} | {fl['circle_max_n']} | {fl['n']} | {fl['m']} | "
                         f"{fl['danger_entries']} | {fmt(fl['all_reached'])} | "
                         f"{fmt(fl['min_separation_m'])} | {fmt(fl['min_obstacle_clearance_m'])} | "
                         f"{json.dumps(fl['params'])} |")
        lines.append("")
    return "\n".join(lines)


def _orca_better(q: dict[str, Any], family: str, key: str) -> str:
    if "orca" not in q or "default" not in q:
        return "-"
    o = q["orca"]["by_family"].get(family, {}).get(key)
    d = q["default"]["by_family"].get(family, {}).get(key)
    if o is None or d is None:
        return "-"
    higher_better = key == "success_rate"
    better = o > d if higher_better else o < d
    return "**yes**" if better else "no"


# -- plots ---------------------------------------------------------------------------------------


def plots(res: dict[str, Any], out: Path) -> list[Path]:
    """Write the PNGs: quality per family, separation histograms, tick time against N."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q = res["quality"]
    variants = res["variants"]
    paths: list[Path] = []
    x = np.arange(len(FAMILIES))
    w = 0.8 / len(variants)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for key, ax, title in (("success_rate", axes[0], "success rate (all arrive in time)"),
                           ("danger_entries", axes[1], "danger entries (sum)")):
        for i, v in enumerate(variants):
            vals = [q[v]["by_family"].get(f, {}).get(key) or 0 for f in FAMILIES]
            ax.bar(x + (i - (len(variants) - 1) / 2) * w, vals, w, label=v)
        ax.set_xticks(x, FAMILIES)
        ax.set_title(title)
        if key == "danger_entries":
            ax.set_yscale("symlog", linthresh=1)
    axes[0].set_ylim(0, 1.05)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Avoidance quality per variant and family ({res['mode']} run, "
                 f"{res['scenario_count']} scenarios)")
    fig.tight_layout()
    paths.append(out / "quality_by_family.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.2))
    seps = [s for v in variants for s in q[v]["separation_samples_m"]]
    hi = max([*seps, 60.0])
    bins = np.linspace(0.0, min(hi, 150.0), 40)
    for v in variants:
        ax.hist(np.clip(q[v]["separation_samples_m"], 0, bins[-1]), bins=bins.tolist(), histtype="step",
                label=v, linewidth=1.5)
    ax.axvline(15.0, color="k", linestyle="--", linewidth=1)
    ax.text(15.5, ax.get_ylim()[1] * 0.9, "r_u = 15 m", fontsize=8)
    ax.set_xlabel("minimum UAV-UAV separation in a scenario (m)")
    ax.set_ylabel("scenarios")
    ax.set_title("Distribution of minimum separation")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "separation_hist.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.2))
    ns = [int(n) for n in res["planner_tick_ms"]]
    ax.loglog(ns, list(res["planner_tick_ms"].values()), "o-", label="APF planner tick")
    orca_pts = [(int(n), v) for n, v in res["orca_step_ms"].items() if v is not None]
    if orca_pts:
        ax.loglog([p[0] for p in orca_pts], [p[1] for p in orca_pts], "s-", label="ORCA (RVO2) doStep")
    ax.set_xlabel("N vehicles (and N obstacles)")
    ax.set_ylabel("median time per tick (ms)")
    ax.set_title("Tick time against N, one core")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths.append(out / "tick_time.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def write(res: dict[str, Any], out: Path, *, draw: bool = True) -> tuple[Path, Path]:
    """Write bench-results.json and bench-results.md (and the plots) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    js = out / "bench-results.json"
    md = out / "bench-results.md"
    js.write_text(json.dumps(res, indent=1) + "\n", encoding="utf-8")
    md.write_text(markdown(res), encoding="utf-8")
    if draw:
        plots(res, out)
    return js, md


def main(argv: list[str] | None = None) -> int:
    """Run, write, and print the Markdown tables."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="the CI-sized run (about a minute)")
    ap.add_argument("--out", default="bench-out", help="output directory (default bench-out/)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--per-family", type=int, default=None, help="cap scenarios per family")
    ap.add_argument("--sizes", default=None, help="tick-time sizes, e.g. 10,100,1000,5000")
    ap.add_argument("--ticks", type=int, default=30, help="timed ticks per size (fewer at large N)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--families", default=None,
                    help="only these families, e.g. traffic,layered (default: all)")
    ap.add_argument("--variants", default=None,
                    help="only these variants, e.g. default,orca (default: all; unknown names are "
                         "listed with the known ones)")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")] if args.sizes else None
    families = None
    if args.families:
        families = tuple(f.strip() for f in args.families.split(",") if f.strip())
        unknown = [f for f in families if f not in FAMILIES]
        if unknown:
            print(f"unknown families: {', '.join(unknown)}; expected some of "
                  f"{', '.join(FAMILIES)}", file=sys.stderr)
            return 2
    variants = None
    if args.variants is not None:
        variants = tuple(v.strip() for v in args.variants.split(",") if v.strip())
        known = quality.all_variants()
        unknown = [v for v in variants if v not in known]
        if unknown or not variants:
            # orca is known only with pyrvo installed: say so rather than leave it a mystery.
            hint = ("; orca needs pyrvo (pip install --no-deps pyrvo)"
                    if "orca" in unknown and not orca.available() else "")
            print(f"unknown variants: {', '.join(unknown) or '(none given)'}; expected some of "
                  f"{', '.join(known)}{hint}", file=sys.stderr)
            return 2
    # After the checks of the arguments, so that a wrong one is the only line printed.
    if not orca.available():
        print("note: pyrvo not installed, ORCA figures are null (pip install --no-deps pyrvo)",
              file=sys.stderr)
    res = collect(args.quick, workers=args.workers, per_family=args.per_family, sizes=sizes,
                  ticks=args.ticks, families=families, variants=variants)
    js, md = write(res, Path(args.out), draw=not args.no_plots)
    print(md.read_text(encoding="utf-8"))
    print(f"wrote {js} and {md}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
