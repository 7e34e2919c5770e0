"""Shared pieces of the real-autopilot flights: config text, geometry, the judge's row."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from tests.sitl.autopilots import AP_HOME, PX4_HOME, Autopilot, offset_home
from tests.sitl.flight import Flight, vehicle_block
from tests.sitl.judge import Track, circle_clearance, closest_approaches, final_distance

DANGER_RADIUS_M = 15.0  # the planner's default r_u
VERTICAL_BAND_M = 10.0  # its vertical_danger_band_m
ARRIVAL_M = 5.0  # judged arrival: the planner's 2 m plus the autopilot's position hold
FLIGHT_TIMEOUT_S = 300.0  # EKF start-up (20-45 s), take-off and the flight itself
TAKEOFF_ALT_M = 20.0


def origin_block(origin: tuple[float, float, float]) -> str:
    """``[origin]`` of a flight."""
    return f"[origin]\nlat_deg = {origin[0]}\nlon_deg = {origin[1]}\nalt_m = {origin[2]}\n"


def daemon_block(flight: Flight, **extra: str) -> str:
    """``[daemon]`` of a flight: auto take-off, flight log and control socket in its directory."""
    keys = {"auto_takeoff": "true", "takeoff_alt_m": str(TAKEOFF_ALT_M),
            "flight_log": f'"{flight.flight_log}"', "control_socket": f'"{flight.control_socket}"',
            "exit_when_arrived": "true", **extra}
    return "[daemon]\n" + "".join(f"{k} = {v}\n" for k, v in keys.items())


def ring(n: int, radius_m: float, phase_deg: float = 90.0) -> list[tuple[float, float]]:
    """``n`` points on a circle round the origin (east, north)."""
    return [(radius_m * math.cos(math.radians(phase_deg + 360.0 * k / n)),
             radius_m * math.sin(math.radians(phase_deg + 360.0 * k / n))) for k in range(n)]


def homes(origin: tuple[float, float, float], points: Sequence[tuple[float, float]]
          ) -> list[tuple[float, float, float]]:
    """Autopilot homes at ENU points of the flight's origin."""
    return [offset_home(origin, e, n) for e, n in points]


def separation_row(tracks: Sequence[Track]) -> dict[str, float | int]:
    """Least 3-D distance of any pair and the danger entries, over the airborne tracks."""
    pairs = closest_approaches([t.airborne(5.0) for t in tracks], DANGER_RADIUS_M, VERTICAL_BAND_M)
    if not pairs:
        return {"min_separation_m": float("nan"), "entries": 0}
    return {"min_separation_m": round(min(p.distance_m for p in pairs), 1),
            "entries": sum(p.entries for p in pairs)}


def obstacle_clearance(tracks: Sequence[Track], center: tuple[float, float], radius_m: float) -> float:
    """Least clearance of any airborne track outside a danger disk."""
    return min(circle_clearance(t.airborne(5.0), center, radius_m) for t in tracks)




@dataclass(frozen=True)
class Crossing:
    """What a flight to goals gave: the daemon's exit status, the tracks and the judge's row."""

    rc: int
    tracks: list[Track]
    misses: list[float]
    row: dict[str, float | int]

    @property
    def all_arrived(self) -> bool:
        """Every vehicle ended within ARRIVAL_M of its goal."""
        return all(m <= ARRIVAL_M for m in self.misses)


def fly_to_goals(f: Flight, aps: Sequence[Autopilot], goals: Sequence[tuple[float, float]],
                 origin: tuple[float, float, float], extra_config: str = "") -> Crossing:
    """One daemon flies ``aps`` to ``goals`` (ENU, take-off height) and exits on arrival."""
    cfg = origin_block(origin) + daemon_block(f) + extra_config
    for ap, g in zip(aps, goals, strict=True):
        cfg += vehicle_block(ap.sysid, ap.daemon_link, (g[0], g[1], TAKEOFF_ALT_M))
    f.start_daemon(cfg)
    for ap in aps:
        f.monitor(ap)
    rc = f.wait_daemon(FLIGHT_TIMEOUT_S)
    tracks = f.tracks(origin)
    misses = [final_distance(t, g) for t, g in zip(tracks, goals, strict=True)]
    row = {"vehicles": len(aps), "arrived": sum(m <= ARRIVAL_M for m in misses), **separation_row(tracks)}
    return Crossing(rc, tracks, misses, row)


__all__ = ["AP_HOME", "PX4_HOME"]
