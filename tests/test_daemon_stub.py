"""End to end with real processes: `sitl-stub` and `companion run` over loopback UDP.

Judged on the stub's truth log, not on what the daemon believes.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.demo import free_udp_ports
from tests.configs import PLANNER, STUB, header, udpout, vehicle
from tests.harness import Stack

pytestmark = pytest.mark.integration

DANGER_M = 15.0
YIELD_STEP_M = 0.5  # the yielder's side step in Fig. 5 is more than this (m)


def fig5_short(ports: list[int], tmp: Path) -> str:
    """Fig. 5 shortened: two crossing UAVs, the later one has flown less and yields.

    UAV 3 waits on its start more than r_u + s (115 m) from UAV 2's line, as in the paper,
    so UAV 2 never has to avoid a vehicle that is still holding.
    """
    return (header(planner=PLANNER, stub=STUB,
                   daemon={"auto_takeoff": True, "takeoff_alt_m": 10.0, "exit_when_arrived": True,
                           "flight_log": tmp / "flight.jsonl"})
            + vehicle(2, udpout(ports[0]), start=(-110.0, 0.0, 0.0), goal=(110.0, 0.0, 10.0))
            + vehicle(3, udpout(ports[1]), keys={"depart_after_s": 3.0},
                      start=(0.0, -125.0, 0.0), goal=(0.0, 110.0, 10.0)))


def test_fig5_short_single_yield_no_danger(tmp_path: Path, stack: Stack) -> None:
    stack.write("fig5.toml", fig5_short(free_udp_ports(2), tmp_path))
    stack.start_stub(2)
    stack.run_daemon(75.0)
    tracks = stack.read_truth()
    a, b = tracks[2], tracks[3]
    for tr, goal in ((a, (110.0, 0.0)), (b, (0.0, 110.0))):
        assert math.dist(tr.enu[-1, :2], goal) < 5.0
    t = np.union1d(a.t, b.t)
    pa = np.stack([np.interp(t, a.t, a.enu[:, k]) for k in range(2)], axis=1)
    pb = np.stack([np.interp(t, b.t, b.enu[:, k]) for k in range(2)], axis=1)
    assert np.min(np.linalg.norm(pa - pb, axis=1)) > DANGER_M
    # Only UAV 3 (shorter travelled distance) changed course: UAV 2 flew its straight line.
    airborne = a.enu[:, 2] > 5.0
    drift = float(np.max(np.abs(a.enu[airborne, 1])))
    assert drift < 2.0
    # UAV 3 gives way by the smallest change of its velocity that passes behind UAV 2:
    # a side step of about a metre (1.0 m measured; 3.1-3.3 m before goal_give_way, when
    # the classic push acted within 2 r_g of the goals), many times what UAV 2 drifts.
    step = float(np.max(np.abs(b.enu[b.enu[:, 2] > 5.0, 0])))
    assert step > YIELD_STEP_M and step > 5.0 * drift, (step, drift)
    # The first yield decision is UAV 3's (in this short copy UAV 2 may briefly join a mutual
    # yield at close range, but its true track above stays on its line).
    first = first_yield(tmp_path / "flight.jsonl")
    assert 3 in first and first[3] <= first.get(2, math.inf)


def first_yield(path: Path) -> dict[int, float]:
    """Time of each system id's first yield event in the flight log."""
    from companion.flightlog import read_flight_log

    out: dict[int, float] = {}
    for r in read_flight_log(path):
        if r.get("event") == "yield":
            out.setdefault(int(r["sysid"]), float(r["t"]))
    return out
