"""`./scripts/demo`: the main job on the embedded default scenario (paper Fig. 6), no hardware."""

from __future__ import annotations

import argparse
import json
import sys
from importlib import resources
from pathlib import Path

import numpy as np

from companion.config import load_config
from companion.flightlog import read_flight_log
from companion.plot import plot_tracks
from companion.report import Tracks, format_table
from companion.scenario import Scenario, scenario_of
from companion.simulate import run_simulation
from sitl_stub.truth import TruthTrack

DEFAULT_OUT = Path("out")
TRUTH_SAMPLE_S = 0.1  # the truth log's physics steps resampled at the planner tick, as simulate


def tracks_from_truth(truth: dict[int, TruthTrack], sc: Scenario,
                      every_s: float = TRUTH_SAMPLE_S) -> Tracks:
    """The scenario's vehicles' true tracks on one time grid (NaN where a vehicle has no truth)."""
    known = [truth[int(i)] for i in sc.ids if int(i) in truth]
    if not known:
        raise ValueError("the truth log has none of the scenario's vehicles")
    t0 = min(float(tr.t[0]) for tr in known)
    t1 = max(float(tr.t[-1]) for tr in known)
    t = np.arange(t0, t1 + 1e-9, every_s)
    pos = np.full((t.shape[0], sc.ids.shape[0], 3), np.nan)
    for n, sysid in enumerate(sc.ids):
        tr = truth.get(int(sysid))
        if tr is None:
            continue
        inside = (t >= tr.t[0]) & (t <= tr.t[-1])
        for k in range(3):
            pos[inside, n, k] = np.interp(t[inside], tr.t, tr.enu[:, k])
    return Tracks(t, pos, sc.ids, sc.starts, sc.goals)


def decisions_from_flight_log(path: str | Path) -> tuple[list[int], list[int]]:
    """System ids that ever yielded and ever escaped, from a `companion run` flight log."""
    yielded: set[int] = set()
    escaped: set[int] = set()
    for rec in read_flight_log(path):
        if rec.get("type") == "event" and rec.get("sysid") is not None:
            if rec.get("event") == "yield":
                yielded.add(int(rec["sysid"]))
            elif rec.get("event") == "escape":
                escaped.add(int(rec["sysid"]))
    return sorted(yielded), sorted(escaped)


def embedded_scenario() -> Path:
    """Path of the scenario shipped inside the package."""
    return Path(str(resources.files("companion") / "data" / "demo.toml"))


def main(argv: list[str] | None = None) -> int:
    """Fly the embedded scenario, print the report, write the plot."""
    ap = argparse.ArgumentParser(prog="demo", description=__doc__)
    ap.add_argument("--json", action="store_true", help="print only the JSON report on stdout")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="directory for the plot and logs")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    path = embedded_scenario()
    cfg = load_config(path)
    res = run_simulation(cfg)
    png = args.out / "demo.png"
    plot_tracks(res.tracks, scenario_of(cfg).obstacles, cfg.planner, png,
                title="companion demo: paper Fig. 6 (simulated)", yielded=res.yielded, escaped=res.escaped)
    if args.json:
        json.dump(res.report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"scenario: {path.name} (paper Fig. 6), in-process simulation")
        print(format_table(res.report))
        print(f"plot: {png}")
    print(f"plot written to {png}", file=sys.stderr)
    return 0 if res.report["system"]["all_reached"] and res.report["system"]["danger_entries"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
