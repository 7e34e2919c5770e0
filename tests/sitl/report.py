"""Print the real-autopilot table from a run's report.jsonl (``scripts/test-sitl --report``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

COLUMNS = [("flight", "flight"), ("autopilot", "autopilot"), ("vehicles", "vehicles"),
           ("arrived", "arrived"), ("time_s", "time s"), ("min_separation_m", "min separation m"),
           ("clearance_m", "clearance m"), ("entries", "entries"), ("notes", "notes")]


def table(rows: list[dict[str, object]]) -> str:
    """A Markdown table of the flights, one row each."""
    head = "| " + " | ".join(h for _, h in COLUMNS) + " |"
    text = ("flight", "autopilot", "notes")
    rule = "|" + "|".join("---" if k in text else "---:" for k, _ in COLUMNS) + "|"
    body = ["| " + " | ".join("" if r.get(k) is None else str(r.get(k)) for k, _ in COLUMNS) + " |"
            for r in rows]
    return "\n".join([head, rule, *body])


def main(argv: list[str]) -> int:
    """Print the table of ``argv[0]``; exit 1 when there is no report."""
    path = Path(argv[0]) if argv else Path("out/sitl/report.jsonl")
    if not path.exists():
        print(f"no real-autopilot report at {path}: run scripts/test-sitl first", file=sys.stderr)
        return 1
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
