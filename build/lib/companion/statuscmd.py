"""`companion status`: the running daemon's vehicles as a table (or JSON), from its control socket."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from companion.config import load_config
from companion.control import Refused, client_socket_paths, request

WATCH_PERIOD_S = 1.0  # --watch refreshes this often
CLEAR = "\x1b[H\x1b[2J"  # cursor home, clear screen (only on a terminal)

COLUMNS = (  # header, record key or function, alignment
    ("ID", "id", ">"), ("SYSID", "sysid", ">"), ("NAME", "name", "<"), ("LINK", "state", "<"),
    ("MODE", "mode", "<"), ("ARMED", "armed", "<"), ("LEG", "leg", ">"),
    ("GOAL_M", "goal_distance_m", ">"), ("AVOID", "avoid", "<"), ("AGE_S", "data_age_s", ">"),
    ("SP_HZ", "setpoint_hz", ">"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the command's arguments."""
    p.add_argument("--config", "-c", help="the daemon's config file (to find its control socket)")
    p.add_argument("--json", action="store_true", help="print the daemon's answer as JSON")
    p.add_argument("--watch", action="store_true",
                   help=f"refresh every {WATCH_PERIOD_S:g} s until Ctrl-C")


def _cell(rec: dict[str, Any], key: str) -> str:
    if key == "avoid":
        return ",".join(w for w, on in (("yield", rec["yielding"]), ("escape", rec["escaping"])) if on) \
            or "-"
    v = rec.get(key)
    if v is None or v == "":
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.1f}"
    return str(v)


def table(result: dict[str, Any]) -> str:
    """The status answer as a fixed-width table, one vehicle per line, then a summary line."""
    rows = [[_cell(r, key) for _, key, _ in COLUMNS] for r in result["vehicles"]]
    widths = [max([len(h)] + [len(r[k]) for r in rows]) for k, (h, _, _) in enumerate(COLUMNS)]

    def line(cells: list[str]) -> str:
        return "  ".join(f"{c:{a}{w}}" for c, w, (_, _, a) in zip(cells, widths, COLUMNS, strict=True)
                         ).rstrip()

    out = [line([h for h, _, _ in COLUMNS])] + [line(r) for r in rows]
    f = result.get("fleet", {})
    out.append(f"ticks {f.get('ticks')}  overruns {f.get('overruns')}  tick p50/p99 "
               f"{f.get('tick_p50_ms')}/{f.get('tick_p99_ms')} ms  setpoints {f.get('setpoints_sent')}")
    return "\n".join(out)


def fetch(config: str | None) -> dict[str, Any]:
    """The daemon's ``status`` result (ControlUnavailable / Refused as one-line errors)."""
    configured = load_config(config).daemon.control_socket if config else ""
    ans = request(client_socket_paths(configured), {"command": "status"})
    if not ans.get("ok"):
        raise Refused(f"status refused: {ans.get('error', 'no reason given')}")
    result = ans.get("result")
    if not isinstance(result, dict) or not isinstance(result.get("vehicles"), list):
        raise Refused("status: unreadable answer from the daemon")
    return result


def main(args: argparse.Namespace) -> int:
    """Print the status once, or every WATCH_PERIOD_S with --watch; 1 when no daemon answers."""
    tty = sys.stdout.isatty()
    try:
        while True:
            result = fetch(args.config)
            text = json.dumps(result, indent=None if args.watch else 2) if args.json else table(result)
            if args.watch and tty and not args.json:
                text = CLEAR + text
            print(text, flush=True)
            if not args.watch:
                return 0
            time.sleep(WATCH_PERIOD_S)
    except KeyboardInterrupt:
        return 0
