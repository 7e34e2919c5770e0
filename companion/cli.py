"""The `companion` command: run, simulate, check-config, plot, status. Mistakes never show a traceback."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from companion import __version__
from companion.errors import CompanionError, ConfigErrors

EX_OK = 0
EX_FAIL = 1
EX_USAGE = 2
EX_CONFIG = 78  # sysexits.h EX_CONFIG: systemd's RestartPreventExitStatus=78 stops restarts

# Each subcommand lives in its own module exposing add_arguments(parser) and main(args) -> int.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("companion.assemble", "fly the configured vehicles over their MAVLink links"),
    "simulate": ("companion.simulate", "fly a scenario in-process with the stub's kinematics"),
    "check-config": ("companion.checkconfig", "validate a config file: prints ok, or exits 78"),
    "plot": ("companion.plot", "draw a flight log (JSON Lines) as a PNG"),
    "status": ("companion.statuscmd", "show the running daemon's vehicles (from its control socket)"),
    "goto": ("companion.retaskcmd", "send a flying vehicle to a point (E N U, or --lat --lon --alt)"),
    "route": ("companion.retaskcmd", "give a flying vehicle a route (a TOML file of points)"),
    "hold": ("companion.retaskcmd", "hold a vehicle where it is (avoiding as ever)"),
    "resume": ("companion.retaskcmd", "resume the route of vehicles on hold"),
}


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(prog="companion", description=__doc__)
    parser.add_argument("--version", action="version", version=f"companion {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod = importlib.import_module(module)
        mod.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    mod = importlib.import_module(args._module)
    try:
        return int(mod.main(args))
    except ConfigErrors as exc:
        for e in exc.errors:
            print(e.one_line(), file=sys.stderr)
        return EX_CONFIG
    except CompanionError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return EX_FAIL
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
