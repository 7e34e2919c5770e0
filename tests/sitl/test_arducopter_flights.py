"""Real ArduCopter SITL flown by the real daemon, judged on ArduCopter's own positions."""

from __future__ import annotations

from tests.sitl.common import (
    AP_HOME,
    ARRIVAL_M,
    DANGER_RADIUS_M,
    FLIGHT_TIMEOUT_S,
    TAKEOFF_ALT_M,
    daemon_block,
    homes,
    obstacle_clearance,
    origin_block,
    ring,
    separation_row,
)
from tests.sitl.flight import Flight, vehicle_block
from tests.sitl.judge import final_distance

OBSTACLE_R_M = 10.0


def test_three_arducopters_cross_past_an_obstacle() -> None:
    starts = ring(3, 90.0)
    goals = [(-e, -n) for e, n in starts]
    with Flight("arducopter-crossing") as f:
        aps = [f.arducopter(i, h) for i, h in enumerate(homes(AP_HOME, starts))]
        cfg = origin_block(AP_HOME) + daemon_block(f)
        cfg += "[[obstacle]]\nname = \"mast\"\ncenter = { east_m = 0.0, north_m = 0.0 }\n"
        cfg += f"danger_radius_m = {OBSTACLE_R_M}\n"
        for ap, g in zip(aps, goals, strict=True):
            cfg += vehicle_block(ap.sysid, ap.daemon_link, (g[0], g[1], TAKEOFF_ALT_M))
        f.start_daemon(cfg)
        for ap in aps:
            f.monitor(ap)
        rc = f.wait_daemon(FLIGHT_TIMEOUT_S)
        tracks = f.tracks(AP_HOME)
        sep = separation_row(tracks)
        clear = obstacle_clearance(tracks, (0.0, 0.0), OBSTACLE_R_M)
        misses = [final_distance(t, g) for t, g in zip(tracks, goals, strict=True)]
        f.report({"autopilot": "ArduCopter", "vehicles": 3,
                  "arrived": sum(m <= ARRIVAL_M for m in misses), **sep,
                  "clearance_m": round(clear, 1)})
        assert rc == 0, f.daemon_output()[-2000:]
        assert all(m <= ARRIVAL_M for m in misses), misses
        assert sep["entries"] == 0 and sep["min_separation_m"] > DANGER_RADIUS_M, sep
        assert clear > 0.0, clear
