"""One daemon flying ArduCopter and PX4 vehicles together through one crossing point."""

from __future__ import annotations

from tests.sitl.autopilots import AP_HOME, ArduCopter, Px4
from tests.sitl.common import (
    DANGER_RADIUS_M,
    fly_to_goals,
    homes,
    ring,
)
from tests.sitl.flight import Flight


def test_arducopters_and_px4s_cross_one_point_under_one_daemon() -> None:
    # Four at a time: two cores keep five SITL vehicles in real time beside the daemon.
    starts = ring(4, 90.0, phase_deg=0.0)
    goals = [(-e, -n) for e, n in starts]
    where = homes(AP_HOME, starts)
    with Flight("mixed-crossing") as f:
        aps: list[ArduCopter | Px4] = [f.arducopter(0, where[0]), f.px4(1, where[1]),
                                       f.arducopter(2, where[2]), f.px4(3, where[3])]
        x = fly_to_goals(f, aps, goals, AP_HOME)
        f.report({"autopilot": "ArduCopter + PX4", **x.row, "clearance_m": None})
        assert x.rc == 0, f.daemon_output()[-2000:]
        assert x.all_arrived, x.misses
        assert x.row["entries"] == 0 and x.row["min_separation_m"] > DANGER_RADIUS_M, x.row
