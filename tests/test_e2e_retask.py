"""Re-tasking a flying vehicle on the whole stack: `companion goto`, `hold`, `resume`, `route`.

`sitl-stub` and `companion run` as processes; the client commands talk to the daemon's
control socket. The flight log's setpoints show each change taking effect at the next tick
(tests/retask_checks.py): after goto the command turns towards the new goal, after hold it
slows down; refused commands (unknown vehicle, a point inside an obstacle or outside the
fence) change nothing.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from companion.demo import free_udp_ports
from companion.flightlog import read_flight_log
from tests.configs import ORIGIN
from tests.harness import Stack
from tests.retask_checks import check_goto_turns_left, check_hold_stops, retasks

pytestmark = pytest.mark.integration

BIN = Path(sys.executable).parent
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


def test_goto_hold_resume_and_refusals_on_a_flying_vehicle(tmp_path: Path, stack: Stack) -> None:
    (port,) = free_udp_ports(1)
    cfg = stack.write("retask.toml", config(port, tmp_path))
    route_file = tmp_path / "r.toml"
    route_file.write_text("route = [{ east_m = 100.0, north_m = 150.0, up_m = 20.0 },\n"
                          "         { east_m = 0.0, north_m = 150.0, up_m = 20.0 }]\n")
    bad_route = tmp_path / "bad.toml"
    bad_route.write_text("route = [{ east_m = 100.0, north_m = 150.0, up_m = 20.0 },\n"
                         "         { east_m = 100.0, nort_m = 150.0 }]\n")
    stack.start_stub(1, truth=False)
    stack.start_daemon()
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
    stack.stop()
    recs = records(tmp_path)
    done = retasks(recs)
    assert done == ["goto [600.0, 300.0, 20.0]", done[1], "resume leg 1/1",
                    "route of 2 points"], done  # the refused ones left no trace
    check_goto_turns_left(recs)
    check_hold_stops(recs)
