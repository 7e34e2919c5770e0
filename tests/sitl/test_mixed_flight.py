"""One daemon flying ArduCopter and PX4 vehicles together through one crossing point."""

from __future__ import annotations

from tests.sitl.autopilots import AP_HOME, ArduCopter, Px4
from tests.sitl.common import (
    ARRIVAL_M,
    DANGER_RADIUS_M,
    FLIGHT_TIMEOUT_S,
    TAKEOFF_ALT_M,
    daemon_block,
    homes,
    origin_block,
    ring,
    separation_row,
)
from tests.sitl.flight import Flight, vehicle_block
from tests.sitl.judge import final_distance


def test_arducopters_and_px4s_cross_one_point_under_one_daemon() -> None:
    # Four at a time: two cores keep five SITL vehicles in real time beside the daemon.
    starts = ring(4, 90.0, phase_deg=0.0)
    goals = [(-e, -n) for e, n in starts]
    where = homes(AP_HOME, starts)
    with Flight("mixed-crossing") as f:
        aps: list[ArduCopter | Px4] = [f.arducopter(0, where[0]), f.px4(1, where[1]),
                                       f.arducopter(2, where[2]), f.px4(3, where[3])]
        cfg = origin_block(AP_HOME) + daemon_block(f)
        for ap, g in zip(aps, goals, strict=True):
            cfg += vehicle_block(ap.sysid, ap.daemon_link, (g[0], g[1], TAKEOFF_ALT_M))
        f.start_daemon(cfg)
        for ap in aps:
            f.monitor(ap)
        rc = f.wait_daemon(FLIGHT_TIMEOUT_S)
        tracks = f.tracks(AP_HOME)
        sep = separation_row(tracks)
        misses = [final_distance(t, g) for t, g in zip(tracks, goals, strict=True)]
        f.report({"autopilot": "ArduCopter + PX4", "vehicles": 4,
                  "arrived": sum(m <= ARRIVAL_M for m in misses), **sep, "clearance_m": None})
        assert rc == 0, f.daemon_output()[-2000:]
        assert all(m <= ARRIVAL_M for m in misses), misses
        assert sep["entries"] == 0 and sep["min_separation_m"] > DANGER_RADIUS_M, sep
