"""Shared pieces of the real-autopilot flights: config text, geometry, the judge's row."""

from __future__ import annotations

import math
from collections.abc import Sequence

from tests.sitl.autopilots import AP_HOME, PX4_HOME, offset_home
from tests.sitl.flight import Flight
from tests.sitl.judge import Track, circle_clearance, closest_approaches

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


__all__ = ["AP_HOME", "PX4_HOME"]
