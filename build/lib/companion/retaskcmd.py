"""`companion goto | route | hold | resume`: re-task a flying vehicle over the control socket.

Each prints the daemon's one-line answer; a refusal (unknown vehicle, a point inside an
obstacle or outside the fence) is printed as ``companion: REASON`` with exit status 1 and
changes nothing. A route file with a mistake is refused before anything is sent (exit 78).
"""

from __future__ import annotations

import argparse
from typing import Any

from companion.config import load_config, load_route_file
from companion.control import Refused, client_socket_paths, request


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the arguments of whichever of the four commands ``p`` is."""
    p.add_argument("--config", "-c", help="the daemon's config file (to find its control socket)")
    name = p.prog.split()[-1]
    if name == "resume":
        p.add_argument("--vehicle", type=int, help="vehicle id (default: every vehicle on hold)")
        return
    p.add_argument("--vehicle", type=int, required=True, help="vehicle id (or system id)")
    if name == "goto":
        p.add_argument("enu", nargs="*", type=float, metavar="E N U",
                       help="east, north, up in metres from the origin")
        p.add_argument("--lat", type=float, help="latitude (degrees), instead of E N U")
        p.add_argument("--lon", type=float, help="longitude (degrees)")
        p.add_argument("--alt", type=float, help="altitude (m above mean sea level)")
        p.add_argument("--hold", type=float, default=0.0, help="hold there this long (s)")
    elif name == "route":
        p.add_argument("file", help="TOML file: route = [{ east_m, north_m, up_m, hold_s, "
                       "speed_mps, acceptance_m }, ...]")


def _goto_request(args: argparse.Namespace) -> dict[str, Any]:
    geo = (args.lat, args.lon, args.alt)
    if any(x is not None for x in geo):
        if args.enu or any(x is None for x in geo):
            raise Refused("goto: give either E N U or all of --lat --lon --alt")
        return {"lat_deg": args.lat, "lon_deg": args.lon, "alt_m": args.alt}
    if len(args.enu) != 3:
        raise Refused("goto: expected three numbers E N U (metres), or --lat --lon --alt")
    e, n, u = args.enu
    return {"east_m": e, "north_m": n, "up_m": u}


def build_request(args: argparse.Namespace) -> dict[str, Any]:
    """The control request of the command line (ConfigErrors for a bad route file)."""
    req: dict[str, Any] = {"command": args.command}
    if args.vehicle is not None:
        req["vehicle"] = args.vehicle
    if args.command == "goto":
        req.update(_goto_request(args))
        if args.hold:
            req["hold_s"] = args.hold
    elif args.command == "route":
        req["points"] = load_route_file(args.file)
    return req


def main(args: argparse.Namespace) -> int:
    """Send the command; print the answer; 1 if refused or no daemon answers."""
    req = build_request(args)
    configured = load_config(args.config).daemon.control_socket if args.config else ""
    ans = request(client_socket_paths(configured), req)
    if not ans.get("ok"):
        raise Refused(str(ans.get("error", "refused without a reason")))
    print(ans.get("result"))
    return 0
