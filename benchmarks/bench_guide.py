"""The global guide's cost on the control loop: inline (update_guide) against the worker thread.

Each tick runs ``Planner.step`` on the ``bench_planner`` fleet (N vehicles, N obstacles, flying
on), then the guide: inline, ``update_guide`` as ``companion simulate`` runs it; threaded, the
daemon's path (``guide_job`` / ``ThreadGuideRunner`` / ``apply_guide`` / ``advance_routes``).
Ticks are paced at the planner's rate, as the daemon paces them, so the worker has the time
between ticks that it has in flight. Printed per N and mode: the loop's time for the tick
(step + guide) median, p99 and max in ms, the worst guide share, the tick of the first route
and the routes held at the end.

Run: ``.venv/bin/python -m benchmarks.bench_guide [--sizes 100,1000] [--ticks 400]``
"""

from __future__ import annotations

import argparse
import statistics
import time

from benchmarks.bench_planner import TICK_S, advance, make_fleet
from companion.config import PlannerConfig
from companion.guideworker import ThreadGuideRunner
from companion.planner import Planner

DEFAULT_SIZES = (100, 1000)
DEFAULT_TICKS = 400


def run(n: int, ticks: int, threaded: bool) -> dict[str, float | int]:
    """One paced run; figures in ms."""
    fleet, obstacles = make_fleet(n)
    planner = Planner(PlannerConfig(), obstacles)
    runner = ThreadGuideRunner() if threaded else None
    tick_ms: list[float] = []
    guide_ms: list[float] = []
    first_route = -1
    next_t = time.perf_counter()
    try:
        for k in range(ticks):
            t0 = time.perf_counter()
            planner.step(advance(fleet, k), TICK_S)
            t1 = time.perf_counter()
            if runner is None:
                planned = planner.update_guide()
            else:
                if not runner.busy:
                    job = planner.guide_job()
                    if job is not None:
                        runner.submit(job)
                done = runner.poll()
                planned = planner.apply_guide(done) if done is not None else []
                planner.advance_routes()
            t2 = time.perf_counter()
            tick_ms.append((t2 - t0) * 1e3)
            guide_ms.append((t2 - t1) * 1e3)
            if planned and first_route < 0:
                first_route = k
            next_t += TICK_S
            time.sleep(max(0.0, next_t - time.perf_counter()))
    finally:
        if runner is not None:
            runner.close()
    srt = sorted(tick_ms)
    return {
        "tick_median_ms": round(statistics.median(srt), 2),
        "tick_p99_ms": round(srt[min(len(srt) - 1, int(0.99 * len(srt)))], 2),
        "tick_max_ms": round(srt[-1], 2),
        "guide_max_ms": round(max(guide_ms), 2),
        "first_route_tick": first_route,
        "routes_held": planner.routes_held,
        "over_budget_ticks": sum(1 for t in tick_ms if t > TICK_S * 1e3),
    }


def main(argv: list[str] | None = None) -> int:
    """Print one Markdown table row per N and mode."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default=",".join(str(s) for s in DEFAULT_SIZES))
    ap.add_argument("--ticks", type=int, default=DEFAULT_TICKS)
    args = ap.parse_args(argv)
    print("| N | guide | tick median ms | tick p99 ms | tick max ms | guide max ms | "
          f"ticks over {TICK_S * 1e3:.0f} ms | first route at tick | routes held |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    for n in (int(s) for s in args.sizes.split(",")):
        for threaded in (False, True):
            r = run(n, args.ticks, threaded)
            print(f"| {n} | {'worker thread' if threaded else 'inline'} | {r['tick_median_ms']} | "
                  f"{r['tick_p99_ms']} | {r['tick_max_ms']} | {r['guide_max_ms']} | "
                  f"{r['over_budget_ticks']} | {r['first_route_tick']} | {r['routes_held']} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
