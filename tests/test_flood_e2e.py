"""A flood on the daemon's UDP port while it flies two stub vehicles (real processes).

The daemon listens on one ``udpin`` link that both stub vehicles send to (a udpout link is a
connected socket: the kernel would drop a flood from another address before the daemon saw
it). Once the vehicles are flying, the test floods that port for 10 s from two other
addresses: valid GLOBAL_POSITION_INT frames claiming vehicle 1's system id (placing it on
its goal, which would stop it if believed) at ~1000 datagrams/s, and random garbage at ~500
datagrams/s -- about 75 times the two vehicles' 20 GLOBAL_POSITION_INT/s. Judged on:

- the daemon's STATUS lines (logged every 10 s, and ``stopped:`` on SIGTERM): tick p99 under
  100 ms, next to no overruns, 10 Hz kept over the control loop's whole life (timed by the
  daemon's own log stamps, from ``links open`` to ``stopped``: the interpreter's start-up,
  slower on a loaded machine, is no part of it), every spoofed frame refused
  (``sysid_conflict``), the garbage dropped by the frame splitter;
- the stub's truth log: both vehicles keep flying north on their lines throughout the flood.
"""

from __future__ import annotations

import re
import signal
import socket
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_stub.truth import read_truth_log
from tests.configs import ORIGIN, STUB, header, udpin, vehicle
from tests.harness import Stack
from tests.stub_process import free_udp_ports

pytestmark = pytest.mark.integration

LAT, LON, ALT = ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m
M_PER_DEG_LAT = 111_320.0
STARTS = {1: (0.0, 0.0), 2: (200.0, 0.0)}  # further apart than the warning ring (115 m)
GOAL_N = 250.0
FLOOD_FOR_S = 10.0  # from the moment both vehicles report flying
READY_WAIT_S = 30.0  # for the daemon's links to open (interpreter start-up under load)
FLYING_WAIT_S = 60.0  # for both take-offs to finish (about 7 s on an idle machine)
GPI_PER_S, GARBAGE_PER_S = 1000, 500
TICK_RATE_HZ = 10.0  # the daemon's default planner.tick_rate_hz
TICKS_KEPT = 0.9  # share of the loop's 10 Hz ticks that must have run (a starved loop runs fewer)


def config(port: int, tmp: Path) -> str:
    text = header(stub=STUB, daemon={"auto_takeoff": True, "takeoff_alt_m": 10.0,
                                     "flight_log": tmp / "flight.jsonl"})
    return text + "".join(vehicle(sysid, udpin(port), start=(e, n, 0.0), goal=(e, GOAL_N, 10.0))
                          for sysid, (e, n) in STARTS.items())


def flood(port: int, seconds: float, sent: dict[str, int]) -> None:
    """Spoofed GLOBAL_POSITION_INT for sysid 1 (on its goal) and garbage, from two sockets."""
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    lat = int((LAT + GOAL_N / M_PER_DEG_LAT) * 1e7)
    lon = int(LON * 1e7)
    rng = np.random.default_rng(7)
    to = ("127.0.0.1", port)
    t0 = time.monotonic()
    boot = 10_000_000
    step = 0.01
    k = 0
    try:
        while (now := time.monotonic()) - t0 < seconds:
            for _ in range(int(GPI_PER_S * step)):
                boot += 1
                msg = mav.global_position_int_encode(boot, lat, lon, int((ALT + 10) * 1000),
                                                     10_000, 0, 0, 0, 0)
                spoof.sendto(msg.pack(mav), to)
                sent["gpi"] += 1
            for _ in range(int(GARBAGE_PER_S * step)):
                junk.sendto(rng.bytes(int(rng.integers(1, 300))), to)
                sent["garbage"] += 1
            k += 1
            time.sleep(max(0.0, t0 + k * step - time.monotonic()))
        sent["seconds"] = int(now - t0)
    finally:
        spoof.close()
        junk.close()


STAMP = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) .*?: (links open|stopped):", re.M)
STATUS = re.compile(r"(status|stopped): .*ticks (\d+) overruns (\d+) tick_p50_ms ([\d.]+) "
                    r"tick_p99_ms ([\d.]+); rejected \d+ bad_crc \d+ bad_sig \d+ unknown_id \d+ "
                    r"ingress_dropped (\d+)(?: \[([^\]]*)\])?")


def test_flood_on_the_daemon_port_is_dropped_and_the_vehicles_keep_flying(
        tmp_path: Path, stack: Stack) -> None:
    port = free_udp_ports(1)[0]
    stack.write("c.toml", config(port, tmp_path))
    truth = stack.truth
    err_path = stack.daemon_log
    sent = {"gpi": 0, "garbage": 0, "seconds": 0}
    daemon = stack.start_daemon()
    # The daemon's udpin socket is bound before the stub sends to it.
    stack.wait_daemon_log("links open:", 1, READY_WAIT_S)
    stack.start_stub(len(STARTS))
    t_stub = time.monotonic()  # the stub's truth-log clock started just before
    # Flood only once both are flying: on a loaded machine start-up takes longer.
    stack.wait_daemon_log("climb -> flying", len(STARTS), FLYING_WAIT_S)
    t_flood = time.monotonic() - t_stub
    flood(port, FLOOD_FOR_S, sent)
    t_end = time.monotonic() - t_stub
    daemon.send_signal(signal.SIGTERM)
    assert daemon.wait(10) == 0
    stack.stop()
    log = err_path.read_text()
    assert "Traceback" not in log
    assert sent["gpi"] >= 10 * 20 * FLOOD_FOR_S, sent  # >= 10x the normal telemetry rate
    rows = [m.groups() for m in STATUS.finditer(log)]
    assert rows and rows[-1][0] == "stopped", log[-3000:]
    assert all(float(r[4]) < 100.0 for r in rows), rows  # tick_p99_ms in every STATUS line
    last = rows[-1]
    stamps = {what: datetime.strptime(at, "%Y-%m-%d %H:%M:%S,%f")
              for at, what in STAMP.findall(log)}
    loop_s = (stamps["stopped"] - stamps["links open"]).total_seconds()
    assert loop_s > FLOOD_FOR_S, stamps  # the loop ran through the whole flood
    assert int(last[1]) >= TICKS_KEPT * TICK_RATE_HZ * loop_s, (loop_s, rows)  # kept 10 Hz
    assert int(last[2]) <= 5, rows  # overruns
    reasons = dict(kv.split("=") for kv in (last[6] or "").split(",") if kv)
    # Every spoofed frame was decoded (under the decode budget) and refused: it claims a
    # system id that another address owns.
    assert int(reasons.get("sysid_conflict", 0)) >= 0.99 * sent["gpi"], (last, sent)
    # The vehicles flew north on their lines through the flood, at speed.
    tracks = read_truth_log(truth)
    for sysid, (e0, _) in STARTS.items():
        tr = tracks[sysid]
        during = (tr.t >= t_flood + 0.5) & (tr.t <= t_end - 0.5)
        assert during.sum() > 100
        n = tr.enu[during, 1]
        assert n[-1] - n[0] > 30.0, (sysid, n[0], n[-1])  # ~9 s: > 3 m/s on average
        assert np.abs(tr.enu[during, 0] - e0).max() < 2.0
        up = tr.enu[during, 2]
        assert up.min() > up[0] - 0.5 and up[-1] > 8.0  # climbing or holding, never sinking
        assert n[-1] < GOAL_N - 5.0  # still on its way when the flood ended: it was tested
