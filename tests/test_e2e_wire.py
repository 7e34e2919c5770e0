"""The daemon's setpoints on the wire, read by pymavlink's own parser, against what autopilots accept.

`companion run` talks to a UDP relay owned by this test, which forwards both ways to a real
`sitl-stub`; every datagram from the daemon is decoded with pymavlink's ``MAVLink`` parser
(not our codec) and each SET_POSITION_TARGET_LOCAL_NED is checked field by field against the
rules ArduCopter and PX4 apply (mavlink-facts.md), and against the daemon's own flight log.
Both masks fly at once (module fixture), as in test_e2e_figs.py.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from collections import defaultdict
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.daemon import STOP_BRAKE_REPEATS
from companion.flightlog import read_flight_log
from tests.configs import STUB, header, udpout, vehicle
from tests.harness import Stack
from tests.stub_process import free_udp_ports
from tests.udp_relay import UdpRelay

pytestmark = pytest.mark.integration

# ENU start -> goal: 1 due north, 2 due east, further apart than the warning ring (115 m) so
# neither deviates and the direction of each setpoint is known.
STARTS = {1: (0.0, 0.0), 2: (200.0, 0.0)}
GOALS = {1: (0.0, 60.0), 2: (260.0, 0.0)}
MASKS = {"velocity": 3527, "velocity+yaw": 2503}
ARDUCOPTER_FRAMES = {1, 7, 8, 9}
PX4_FRAMES = {1, 8}
VELOCITY_BITS = 0b111000  # set = ignore: must be clear for a velocity target
PX4_MIN_HZ = 2.0  # OFFBOARD needs a setpoint stream above this rate
PX4_RATE_WINDOW_S = 1.0  # ... judged over every window this long
PX4_LOSS_S = 1.0  # COM_OF_LOSS_T: a longer gap triggers PX4's offboard-loss failsafe


def config(port: int, mask: str, tmp: Path) -> str:
    text = header(stub=STUB, daemon={"auto_takeoff": True, "takeoff_alt_m": 10.0, "exit_when_arrived": True,
                                     "setpoint_mask": mask, "flight_log": tmp / "flight.jsonl"})
    # Both on one link: each vehicle hears the other's setpoints and must be told apart.
    return text + "".join(vehicle(sysid, udpout(port), start=(*STARTS[sysid], 0.0), goal=(e, n, 10.0))
                          for sysid, (e, n) in GOALS.items())


async def fly(mask: str, tmp: Path) -> tuple[list[tuple[float, Any]], list[bytes]]:
    relay_port, stub_port = free_udp_ports(2)
    (tmp / "stub.toml").write_text(config(stub_port, mask, tmp))
    (tmp / "daemon.toml").write_text(config(relay_port, mask, tmp))
    loop = asyncio.get_running_loop()
    transport, relay = await loop.create_datagram_endpoint(
        lambda: UdpRelay(("127.0.0.1", stub_port)), local_addr=("127.0.0.1", relay_port))
    try:
        with Stack(tmp) as stack:
            stack.start_stub(len(GOALS), cfg=tmp / "stub.toml", truth=False)
            # The relay forwards on this loop while the daemon flies in a thread.
            await asyncio.to_thread(stack.run_daemon, 60.0, cfg=tmp / "daemon.toml")
    finally:
        transport.close()
    parser = mavlink.MAVLink(None)  # pymavlink's own parser; a bad CRC raises
    msgs: list[tuple[float, Any]] = []
    raw: list[bytes] = []
    for t, data in relay.to_stub:
        raw.append(data)
        for m in parser.parse_buffer(data) or []:
            msgs.append((t, m))
    return msgs, raw


Flown = tuple[list[tuple[float, Any]], list[bytes], Path]


def fly_in_thread(mask: str, tmp: Path) -> Flown:
    msgs, raw = asyncio.run(fly(mask, tmp))
    return msgs, raw, tmp


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Future[Flown]]]:
    """Both masks' flights, started at once; each cleans up its own processes."""
    with ThreadPoolExecutor(len(MASKS)) as pool:
        yield {m: pool.submit(fly_in_thread, m, tmp_path_factory.mktemp("wire")) for m in MASKS}


@pytest.mark.parametrize("mask", list(MASKS))
def test_setpoints_as_arducopter_and_px4_read_them(
        mask: str, flights: dict[str, Future[Flown]]) -> None:
    msgs, raw, tmp_path = flights[mask].result()
    assert all(d[0] == 0xFD for d in raw)  # MAVLink 2 framing throughout
    sp: dict[int, list[tuple[float, Any]]] = defaultdict(list)
    for t, m in msgs:
        assert (m.get_srcSystem(), m.get_srcComponent()) == (250, 191)
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            sp[m.target_system].append((t, m))
    assert set(sp) == set(GOALS)  # nothing addressed to a system that is not ours
    for sysid, rows in sp.items():
        assert len(rows) > 50
        boot = [m.time_boot_ms for _, m in rows]
        assert all(b2 > b1 for b1, b2 in itertools.pairwise(boot)), "time_boot_ms"
        for _, m in rows:
            assert m.target_component == 1
            assert m.coordinate_frame == 1  # LOCAL_NED
            assert m.coordinate_frame in ARDUCOPTER_FRAMES & PX4_FRAMES
            assert m.type_mask == MASKS[mask]
            assert m.type_mask & VELOCITY_BITS == 0  # velocity used ...
            assert m.type_mask & 0b111 == 0b111 and m.type_mask & 0b111000000 == 0b111000000
            v = (m.vx, m.vy, m.vz)
            assert all(math.isfinite(x) for x in v)
            assert math.hypot(m.vx, m.vy) <= 10.0 + 1e-3  # max_speed_mps
            assert abs(m.vz) <= 2.0 + 1e-3  # max_climb_mps
            if mask == "velocity+yaw":
                assert math.isfinite(m.yaw) and -math.pi - 1e-6 <= m.yaw <= math.pi + 1e-6
        # Streamed at the tick rate: we promise >= 5 Hz over the flight; PX4 needs more than
        # 2 Hz in every second and fails over after a gap of COM_OF_LOSS_T (mavlink-facts.md).
        # A single late tick on a loaded machine (one ~0.6 s gap seen) breaks neither.
        arrivals = np.array([tt for tt, _ in rows])
        assert len(arrivals) / (arrivals[-1] - arrivals[0]) >= 5.0
        assert np.diff(arrivals).max() < PX4_LOSS_S
        starts = arrivals[arrivals <= arrivals[-1] - PX4_RATE_WINDOW_S]
        in_window = np.searchsorted(arrivals, starts + PX4_RATE_WINDOW_S) - np.searchsorted(
            arrivals, starts)
        assert in_window.min() > PX4_MIN_HZ * PX4_RATE_WINDOW_S, in_window.min()
        # Heading: vehicle 1 flies due north (+x NED), vehicle 2 due east (+y NED).
        fast = [m for _, m in rows if math.hypot(m.vx, m.vy) > 5.0]
        assert fast
        if sysid == 1:
            assert all(m.vx > 4.0 and abs(m.vy) < 1.0 for m in fast)
        else:
            assert all(m.vy > 4.0 and abs(m.vx) < 1.0 for m in fast)
        if mask == "velocity+yaw":
            want = 0.0 if sysid == 1 else math.pi / 2  # NED yaw: 0 north, clockwise
            assert all(abs(math.remainder(m.yaw - want, 2 * math.pi)) < 0.2 for m in fast[5:])
        last = rows[-1][1]
        assert (last.vx, last.vy, last.vz) == (0.0, 0.0, 0.0)  # braked on exit
    # The numbers are the planner's ENU command, swapped to NED: compare with the flight log.
    cmd: dict[tuple[int, int], list[float]] = {}
    for r in read_flight_log(tmp_path / "flight.jsonl"):
        if r.get("type") == "step":
            for v in r["vehicles"]:
                if v.get("cmd") is not None:
                    cmd[(int(v["sysid"]), int(float(r["t"]) * 1000.0))] = v["cmd"]
    matched = 0
    for sysid, rows in sp.items():
        # The stop's brake setpoints are not in the flight log's steps (and the first one can
        # share a millisecond with the last tick): leave them out of the match.
        for _, m in rows[:-STOP_BRAKE_REPEATS]:
            # The log's t is rounded to 0.1 ms, time_boot_ms truncated to 1 ms.
            c = next((cmd[k] for dt in (0, -1, 1) if (k := (sysid, m.time_boot_ms + dt)) in cmd),
                     None)
            if c is None:
                continue
            matched += 1
            e, n, u = c
            assert (m.vx, m.vy, m.vz) == pytest.approx((n, e, -u), abs=1e-3)
    assert matched > 0.8 * sum(len(r) - STOP_BRAKE_REPEATS for r in sp.values())
