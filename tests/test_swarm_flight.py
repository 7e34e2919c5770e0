"""Swarm mode end to end: one `companion run` per stub vehicle, sharing state through a real
Mosquitto (TLS, passwords, ACL); judged on the stub's truth log (harness: tests/swarm_flight.py).

Shortened copies of Figs. 5 and 6 (written here) keep each flight well under a minute.
"""

from __future__ import annotations

import asyncio
import math
import ssl
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiomqtt
import numpy as np
import pytest

from companion.config import GeoPoint
from companion.geodesy import EnuFrame
from companion.swarm.codec import VehicleState, encode_state
from sitl_stub.truth import TruthTrack
from tests.mosquitto_fixture import Mosquitto, make_pki
from tests.swarm_flight import Flight

pytestmark = [pytest.mark.swarm, pytest.mark.integration]

DANGER_M = 15.0
YIELD_STEP_M = 0.5  # the yielder's side step in Fig. 5 is more than this (m)

# sysid: (start ENU, goal ENU, depart_after_s). As tests/test_daemon_stub.py's short Fig. 5:
# UAV 3 departs later, has flown less at the crossing and yields; it starts outside UAV 2's
# warning ring so UAV 2 never has to yield to it while it holds.
FIG5 = {
    2: ((-110.0, 0.0), (110.0, 0.0), 0.0),
    3: ((0.0, -125.0), (0.0, 110.0), 3.0),
}
FIG6 = {  # Fig. 6 at 0.4 scale: three UAVs, 1 and 2 cross, among four obstacles
    1: ((0.0, 0.0), (320.0, 100.0), 0.0),
    2: ((0.0, 80.0), (320.0, 0.0), 0.0),
    3: ((0.0, 160.0), (320.0, 180.0), 0.0),
}
FIG6_OBSTACLES = [((88.0, 32.0), 18.0), ((120.0, 132.0), 15.0), ((180.0, 68.0), 20.0),
                  ((224.0, 168.0), 12.0)]


def min_separation(tracks: dict[int, TruthTrack]) -> float:
    """Smallest horizontal distance between any two vehicles over the flight (truth)."""
    best = math.inf
    ids = sorted(tracks)
    for a in ids:
        for b in ids:
            if a < b:
                ta, tb = tracks[a], tracks[b]
                t = np.union1d(ta.t, tb.t)
                pa = np.stack([np.interp(t, ta.t, ta.enu[:, k]) for k in range(2)], axis=1)
                pb = np.stack([np.interp(t, tb.t, tb.enu[:, k]) for k in range(2)], axis=1)
                best = min(best, float(np.min(np.linalg.norm(pa - pb, axis=1))))
    return best


def check_arrived_and_safe(f: Flight) -> dict[int, TruthTrack]:
    tracks = f.truth()
    for i, (_, goal, _) in f.vehicles.items():
        assert math.dist(tracks[i].enu[-1, :2], goal) < 5.0, f"vehicle {i} did not arrive"
    assert min_separation(tracks) > DANGER_M
    for c, r in f.obstacles:
        for i, tr in tracks.items():
            assert np.min(np.linalg.norm(tr.enu[:, :2] - np.array(c), axis=1)) > r, \
                f"vehicle {i} entered obstacle at {c}"
    return tracks


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Mosquitto]:
    with Mosquitto(tmp_path / "broker", make_pki(tmp_path / "pki")) as b:
        yield b


async def forge(b: Mosquitto, as_user: str, topic_sysid: int, claimed: VehicleState) -> None:
    """Publish ``claimed`` on ``as_user``'s own state topic (allowed by the ACL)."""
    ctx = ssl.create_default_context(cafile=str(b.pki.ca_crt))
    async with aiomqtt.Client("127.0.0.1", b.port, username=as_user, password=b.password(as_user),
                              tls_context=ctx, timeout=5) as c:
        await c.publish(b.topics.state(topic_sysid), encode_state(claimed), qos=1)


async def test_fig5_swarm_only_one_uav_yields(tmp_path: Path, broker: Mosquitto) -> None:
    f = Flight(tmp_path, broker, FIG5, [])
    await f.start()
    try:
        await f.until(lambda: f.events(2, "yield") or f.events(3, "yield"), 60.0, "a yield")
        # A forged "vehicle 2" right on UAV 3's path, sent by vehicle 4 on its own topic.
        frame = EnuFrame(GeoPoint(-35.363261, 149.165230, 584.0))
        lat, lon, alt = frame.to_geodetic(np.array([0.0, 20.0, 10.0]))
        await forge(broker, "vehicle4", 4, VehicleState(
            2, int(time.time() * 1000), 10**9, float(lat), float(lon), float(alt), (0.0, 0.0, 0.0),
            0.0, GeoPoint(float(lat), float(lon), float(alt)), "manual"))
        await f.until(lambda: f.events(2, "swarm_reject") and f.events(3, "swarm_reject"), 10.0,
                      "forgery rejected")
        await f.until(f.all_arrived, 90.0, "every vehicle arrived")
    finally:
        codes = await f.stop()
    assert codes["d2"] == 0 and codes["d3"] == 0, (f.stderr("d2"), f.stderr("d3"))
    for i in (2, 3):
        rej = f.events(i, "swarm_reject")
        assert len(rej) == 1 and rej[0]["detail"].startswith("sysid_mismatch")
        assert "rejected (sysid_mismatch, 1 so far)" in f.stderr(f"d{i}")
    tracks = check_arrived_and_safe(f)
    # Each daemon knew the other only through the broker, yet only UAV 3 (shorter travelled
    # distance) changed course: UAV 2 flew its straight line.
    a = tracks[2]
    drift = float(np.max(np.abs(a.enu[a.enu[:, 2] > 5.0, 1])))
    assert drift < 2.0
    b = tracks[3]
    # UAV 3 gives way by the smallest change of its velocity that passes behind UAV 2:
    # a side step of about a metre (1.0 m measured; 3.1-3.3 m before goal_give_way, when
    # the classic push acted within 2 r_g of the goals), many times what UAV 2 drifts.
    step = float(np.max(np.abs(b.enu[b.enu[:, 2] > 5.0, 0])))
    assert step > YIELD_STEP_M and step > 5.0 * drift, (step, drift)
    assert f.events(3, "yield") and not f.events(2, "yield")


async def test_fig6_three_daemons_all_reach_no_danger(tmp_path: Path, broker: Mosquitto) -> None:
    f = Flight(tmp_path, broker, FIG6, FIG6_OBSTACLES)
    await f.start()
    try:
        await f.until(f.all_arrived, 120.0, "every vehicle arrived")
    finally:
        codes = await f.stop()
    assert all(codes[f"d{i}"] == 0 for i in FIG6), [f.stderr(f"d{i}") for i in FIG6]
    check_arrived_and_safe(f)


async def test_broker_killed_mid_flight_brake_hold_resume(tmp_path: Path, broker: Mosquitto) -> None:
    f = Flight(tmp_path, broker, FIG5, [],
               swarm_extra="state_stale_s = 1.0\nbrake_after_s = 1.5\n")
    await f.start()
    try:
        # Kill the broker once they are in each other's warning ring.
        await f.until(lambda: f.events(3, "yield") or f.events(2, "yield"), 60.0, "a yield")
        broker.kill()
        await f.until(lambda: f.events(2, "swarm_brake") and f.events(3, "swarm_brake"), 15.0,
                      "both braked")
        await asyncio.sleep(3.0)  # hold
        broker.start()
        await f.until(lambda: f.events(2, "swarm_brake_end") and f.events(3, "swarm_brake_end"),
                      20.0, "brake released")
        await f.until(f.all_arrived, 90.0, "every vehicle arrived")
    finally:
        codes = await f.stop()
    assert codes["d2"] == 0 and codes["d3"] == 0
    tracks = check_arrived_and_safe(f)
    # They held: for at least a second during the outage both true speeds were near zero.
    t = np.arange(0.0, min(tr.t[-1] for tr in tracks.values()), 0.1)
    speeds = [np.hypot(np.interp(t, tr.t, tr.vel[:, 0]), np.interp(t, tr.t, tr.vel[:, 1]))
              for tr in tracks.values()]
    airborne = [np.interp(t, tr.t, tr.enu[:, 2]) > 5.0 for tr in tracks.values()]
    both_still = (speeds[0] < 0.5) & (speeds[1] < 0.5) & airborne[0] & airborne[1]
    assert _longest_run(both_still) * 0.1 >= 1.0


def _longest_run(mask: np.ndarray[Any, Any]) -> int:
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best
