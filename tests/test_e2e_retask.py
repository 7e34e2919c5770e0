"""Re-tasking a flying vehicle on the whole stack: `companion goto`, `hold`, `resume`, `route`.

`sitl-stub` and `companion run` as processes; the client commands talk to the daemon's
control socket. The flight log's setpoints show each change taking effect at the next tick:
after goto the command turns towards the new goal, after hold it slows down; refused
commands (unknown vehicle, a point inside an obstacle or outside the fence) change nothing.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from companion.demo import free_udp_ports, stop_process
from companion.flightlog import read_flight_log
from tests.configs import ORIGIN

pytestmark = pytest.mark.integration

BIN = Path(sys.executable).parent
READY_TIMEOUT_S = 15.0
TICK_S = 0.1
CRUISE_WAIT_S = 25.0  # take-off (~10 s) and speeding up towards the far goal


def config(port: int, tmp: Path) -> str:
    return f"""
[origin]
lat_deg = {ORIGIN.lat_deg}
lon_deg = {ORIGIN.lon_deg}
alt_m = {ORIGIN.alt_m}

[stub]
position_estimate_s = 1.0
takeoff_ready_s = 2.0

[daemon]
auto_takeoff = true
flight_log = "{tmp / 'flight.jsonl'}"
control_socket = "{tmp / 'ctl' / 'control.sock'}"

[fence]
center = {{ east_m = 0.0, north_m = 0.0 }}
radius_m = 800.0

[[obstacle]]
center = {{ east_m = -300.0, north_m = 0.0 }}
danger_radius_m = 30.0

[[vehicle]]
system_id = 1
link = "udpout:127.0.0.1:{port}"
start = {{ east_m = 0.0, north_m = 0.0, up_m = 0.0 }}
goal = {{ east_m = 700.0, north_m = 0.0, up_m = 20.0 }}
"""


def client(cfg: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN / "companion"), *args, "--config", str(cfg)],
                          check=False, capture_output=True, text=True, timeout=30)


def records(tmp: Path) -> list[dict[str, Any]]:
    return list(read_flight_log(tmp / "flight.jsonl"))


def steps_around(recs: list[dict[str, Any]], t: float) -> tuple[list[float], list[float]]:
    """The last command sent before ``t`` and the first after it (vehicle 1, ENU m/s)."""
    before = after = None
    for r in recs:
        if r["type"] != "step" or r["vehicles"][0]["cmd"] is None:
            continue
        if r["t"] <= t:
            before = r
        elif after is None:
            after = r
    assert before is not None and after is not None
    assert after["t"] - t <= TICK_S + 0.05  # the very next tick
    return before["vehicles"][0]["cmd"], after["vehicles"][0]["cmd"]


def event(recs: list[dict[str, Any]], detail_start: str) -> dict[str, Any]:
    (e,) = [r for r in recs if r["type"] == "event" and r["event"] == "retask"
            and str(r["detail"]).startswith(detail_start)]
    return e


def test_goto_hold_resume_and_refusals_on_a_flying_vehicle(tmp_path: Path) -> None:
    (port,) = free_udp_ports(1)
    cfg = tmp_path / "retask.toml"
    cfg.write_text(config(port, tmp_path))
    route_file = tmp_path / "r.toml"
    route_file.write_text("route = [{ east_m = 100.0, north_m = 150.0, up_m = 20.0 },\n"
                          "         { east_m = 0.0, north_m = 150.0, up_m = 20.0 }]\n")
    bad_route = tmp_path / "bad.toml"
    bad_route.write_text("route = [{ east_m = 100.0, north_m = 150.0, up_m = 20.0 },\n"
                         "         { east_m = 100.0, nort_m = 150.0 }]\n")
    with (tmp_path / "stub.log").open("wb") as sl, (tmp_path / "daemon.log").open("wb") as dl:
        stub = subprocess.Popen([str(BIN / "sitl-stub"), "--config", str(cfg)], stderr=sl)
        daemon: subprocess.Popen[bytes] | None = None
        try:
            deadline = time.monotonic() + READY_TIMEOUT_S
            while "vehicle 1" not in (tmp_path / "stub.log").read_text():
                assert stub.poll() is None and time.monotonic() < deadline
                time.sleep(0.1)
            daemon = subprocess.Popen([str(BIN / "companion"), "run", "--config", str(cfg)],
                                      stderr=dl)
            time.sleep(CRUISE_WAIT_S)
            # Refused: nothing changes.
            r = client(cfg, "goto", "--vehicle", "9", "10", "10", "20")
            assert r.returncode == 1 and r.stderr.strip() == \
                "companion: unknown vehicle 9 (known: 1)", r.stderr
            r = client(cfg, "goto", "--vehicle", "1", "-300", "10", "20")
            assert r.returncode == 1 and "inside an obstacle" in r.stderr, r.stderr
            r = client(cfg, "goto", "--vehicle", "1", "900", "0", "20")
            assert r.returncode == 1 and "outside the fence" in r.stderr, r.stderr
            r = client(cfg, "route", "--vehicle", "1", str(bad_route))
            assert r.returncode == 78 and "route[1].nort_m: unknown key" in r.stderr, r.stderr
            r = client(cfg, "resume")
            assert r.returncode == 1 and "no vehicle is on hold" in r.stderr
            # goto: ahead and to the left (within the planner's brake angle: it turns at once).
            r = client(cfg, "goto", "--vehicle", "1", "600", "300", "20")
            assert r.returncode == 0 and r.stdout.strip() == \
                "sysid 1: goal [600.0, 300.0, 20.0] (leg 1/1)", (r.stdout, r.stderr)
            time.sleep(4.0)
            r = client(cfg, "hold", "--vehicle", "1")
            assert r.returncode == 0 and r.stdout.startswith("sysid 1: holding at"), r.stderr
            time.sleep(8.0)
            st = json.loads(client(cfg, "status", "--json").stdout)
            assert st["vehicles"][0]["leg"] == "paused 1/1"
            r = client(cfg, "resume", "--vehicle", "1")
            assert r.returncode == 0 and r.stdout.strip() == "resumed sysid 1 (leg 1/1)"
            r = client(cfg, "route", "--vehicle", "1", str(route_file))
            assert r.returncode == 0 and r.stdout.strip() == \
                "sysid 1: route of 2 points (leg 1/2)", r.stderr
            time.sleep(1.0)
            st = json.loads(client(cfg, "status", "--json").stdout)
            assert st["vehicles"][0]["leg"] == "1/2"
        finally:
            if daemon is not None:
                stop_process(daemon)
            stop_process(stub)
    recs = records(tmp_path)
    retasks = [r["detail"] for r in recs if r["type"] == "event" and r["event"] == "retask"]
    assert retasks == ["goto [600.0, 300.0, 20.0]", retasks[1], "resume leg 1/1",
                       "route of 2 points"], retasks  # the refused ones left no trace
    # goto: the next tick's command turns left, towards the new goal (at the planner's
    # turn rate), and keeps turning until it points there.
    g = event(recs, "goto")
    b, a = steps_around(recs, g["t"])
    assert math.hypot(b[0], b[1]) > 5.0 and abs(b[1]) < 0.5  # it was cruising east
    turn = math.degrees(math.atan2(a[1], a[0]) - math.atan2(b[1], b[0]))
    assert a[1] > b[1] + 0.01 and 0.0 < turn <= 30.0 * TICK_S + 0.5, (b, a)
    later = [r["vehicles"][0]["cmd"] for r in recs if r["type"] == "step"
             and g["t"] + 2.0 < r["t"] < g["t"] + 3.5 and r["vehicles"][0]["cmd"]]
    assert later and all(c[1] > 0.15 * math.hypot(c[0], c[1]) for c in later), later
    # hold: the next tick's command is slower, and a few seconds later it has stopped.
    h = event(recs, "hold")
    b, a = steps_around(recs, h["t"])
    assert math.hypot(a[0], a[1]) < math.hypot(b[0], b[1]) - 0.1, (b, a)
    after = [r["vehicles"][0] for r in recs if r["type"] == "step" and h["t"] < r["t"]
             < h["t"] + 8.0]
    speed = [math.hypot(v["vel"][0], v["vel"][1]) for v in after]
    stop = next(k for k, s in enumerate(speed) if s < 0.5)  # StopIteration: it never stopped
    assert stop * TICK_S < 6.0
    held_at = after[stop]["pos"]
    assert all(math.dist(v["pos"][:2], held_at[:2]) < 3.0 and s < 1.0
               for v, s in zip(after[stop:], speed[stop:], strict=True)), speed[stop:]
