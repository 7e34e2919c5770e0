"""`companion goto | route | hold | resume`: re-task a flying vehicle over the control socket.

Each prints the daemon's one-line answer; a refusal (unknown vehicle, a point inside an
obstacle or outside the fence) is printed as ``companion: REASON`` with exit status 1 and
changes nothing. A route file with a mistake is refused before anything is sent (exit 78).

With ``--mqtt`` (swarm mode) the command goes to the vehicle's MQTT command topic instead,
through the broker named by the ``[swarm]`` section of ``--config`` (a daemon's config, or a
ground station's file with only ``[swarm]``, whose credentials are an operator's); the
vehicle is then its system id, and only the daemon that flies it answers
(companion.swarm.commands).
"""

from __future__ import annotations

import argparse
from typing import Any

from companion.config import load_config, load_route_file, load_swarm_section
from companion.control import Refused, client_socket_paths, request


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the arguments of whichever of the four commands ``p`` is."""
    p.add_argument("--config", "-c", help="the daemon's config file (to find its control socket; "
                   "with --mqtt: the [swarm] broker settings)")
    p.add_argument("--mqtt", action="store_true",
                   help="send over the swarm's MQTT command topic of the vehicle (system id) "
                   "instead of the local control socket")
    name = p.prog.split()[-1]
    if name == "resume":
        p.add_argument("--vehicle", type=int, help="vehicle id (default: every vehicle on hold; "
                       "required with --mqtt)")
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


def _over_mqtt(args: argparse.Namespace, req: dict[str, Any]) -> dict[str, Any]:
    from companion.swarm.codec import MAX_SYSID, MIN_SYSID, Topics
    from companion.swarm.remote import request_over_mqtt
    from companion.swarm.security import swarm_settings

    if not args.config:
        raise Refused("--mqtt needs --config FILE with a [swarm] section (the broker)")
    if args.vehicle is None:
        raise Refused("--mqtt needs --vehicle SYSID (the system id of one vehicle)")
    if not MIN_SYSID <= args.vehicle <= MAX_SYSID:
        raise Refused(f"--vehicle {args.vehicle}: a system id is {MIN_SYSID} to {MAX_SYSID}")
    s = load_swarm_section(args.config)
    settings = swarm_settings(s, args.config)
    return request_over_mqtt(settings, Topics(s.topic_prefix, s.swarm_name), args.vehicle, req)


def main(args: argparse.Namespace) -> int:
    """Send the command; print the answer; 1 if refused or no daemon answers."""
    req = build_request(args)
    if args.mqtt:
        ans = _over_mqtt(args, req)
    else:
        configured = load_config(args.config).daemon.control_socket if args.config else ""
        ans = request(client_socket_paths(configured), req)
    if not ans.get("ok"):
        raise Refused(str(ans.get("error", "refused without a reason")))
    print(ans.get("result"))
    return 0
