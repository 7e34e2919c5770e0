"""`./scripts/demo`: the main job on the embedded default scenario (paper Fig. 6), no hardware."""

from __future__ import annotations

import argparse
import json
import sys
from importlib import resources
from pathlib import Path

from companion.config import load_config
from companion.plot import plot_tracks
from companion.report import format_table
from companion.scenario import scenario_of
from companion.simulate import run_simulation

DEFAULT_OUT = Path("out")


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
