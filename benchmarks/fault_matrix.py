"""`scripts/fault-matrix`: fly Fig. 6 and circle-swap-8 on the stub under each fault cell.

Writes OUT/fault-matrix.{json,md}; exit 1 if a required cell (<= 10 % loss, <= 100 ms
latency, 2 m GPS noise) has a danger entry or a vehicle that did not arrive.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from benchmarks.faultrun import SCENARIOS, Cell, Result, as_row, fly, fmt_sep

CELLS = [
    Cell("baseline", required=True),
    Cell("loss 10 %", loss_pct=10, required=True),
    Cell("loss 30 %", loss_pct=30),
    Cell("latency 100 ms +-20", latency_ms=100, jitter_ms=20, required=True),
    Cell("latency 300 ms +-60", latency_ms=300, jitter_ms=60),
    Cell("gps 2 m + glitches", gps_noise_m=2, gps_glitch_per_min=1.0, gps_glitch_m=10.0, required=True),
    Cell("gps 5 m + glitches", gps_noise_m=5, gps_glitch_per_min=1.0, gps_glitch_m=10.0),
    Cell("10 % + 100 ms + 2 m", loss_pct=10, latency_ms=100, jitter_ms=20, gps_noise_m=2,
         gps_glitch_per_min=1.0, gps_glitch_m=10.0, required=True),
    Cell("30 % + 300 ms + 5 m", loss_pct=30, latency_ms=300, jitter_ms=60, gps_noise_m=5,
         gps_glitch_per_min=1.0, gps_glitch_m=10.0),
    Cell("link cut 10 s (UAV 1)", link_cut_at_s=30, link_cut_for_s=10),
    Cell("reboot mid-flight (UAV 1)", reboot_at_s=35),
    Cell("daemon SIGKILL + restart", sigkill_at_s=35),
]
SCENARIO_NAMES = ("fig6-multi-obstacle", "circle-swap-8")


def table(results: list[Result], required: set[str]) -> str:
    """Markdown table of the results."""
    out = ["| scenario | cell | arrived | danger entries | min sep (m) | min clearance (m) | "
           "time (s) | what the daemon did |", "|---|---|---|---|---|---|---|---|"]
    for r in results:
        mark = " (required)" if r.cell in required else ""
        verdict = "" if r.cell not in required else (" OK" if r.ok else " **FAIL**")
        did = "; ".join(r.notes) or "-"
        if r.travelled_before_kill_m is not None:
            did += (f"; travelled {r.travelled_before_kill_m:.0f} m saved before the kill, "
                    f"{r.travelled_after_restart_m or 0:.0f} m at the end")
        out.append(f"| {r.scenario} | {r.cell}{mark} | {r.arrived}/{r.vehicles}{verdict} | "
                   f"{r.danger_entries} | {fmt_sep(r.min_separation_m)} | "
                   f"{fmt_sep(r.min_clearance_m)} | {r.duration_s:.0f} | {did} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """Run the matrix (cells in parallel) and write the reports."""
    ap = argparse.ArgumentParser(prog="fault-matrix", description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("out/fault-matrix"))
    ap.add_argument("--jobs", "-j", type=int, default=2)
    ap.add_argument("--scale", type=float, default=1.0, help="shrink distances (default 1)")
    ap.add_argument("--cells", default="", help="comma-separated cell numbers (default all)")
    ap.add_argument("--scenarios", default=",".join(SCENARIO_NAMES))
    args = ap.parse_args(argv)
    cells = [CELLS[int(k)] for k in args.cells.split(",")] if args.cells else CELLS
    jobs = [(s, c) for c in cells for s in args.scenarios.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)

    def run(job: tuple[str, Cell]) -> Result:
        s, c = job
        slug = "".join(ch if ch.isalnum() else "-" for ch in c.name)
        r = fly(SCENARIOS / f"{s}.toml", c, args.out / s / slug, scale=args.scale)
        print(f"{s} / {c.name}: {r.arrived}/{r.vehicles} arrived, {r.danger_entries} danger, "
              f"min sep {fmt_sep(r.min_separation_m)} m", file=sys.stderr, flush=True)
        return r

    with ThreadPoolExecutor(args.jobs) as ex:
        results = list(ex.map(run, jobs))
    required = {c.name for c in cells if c.required}
    (args.out / "fault-matrix.json").write_text(json.dumps([as_row(r) for r in results],
                                                           indent=1))
    md = table(results, required)
    (args.out / "fault-matrix.md").write_text(md + "\n")
    print(md)
    bad = [r for r in results if r.cell in required and not r.ok]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
