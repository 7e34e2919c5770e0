"""Re-tasking a flying swarm vehicle over MQTT, on real processes.

A real Mosquitto (TLS, passwords, the ACL with an operator), `sitl-stub` and `companion run`
in swarm mode (the harness of tests/swarm_flight.py); the operator runs `companion goto|hold
--mqtt` with a ground-station file that has only a [swarm] section. A goto changes the goal
the daemon publishes on its state topic and the next tick turns towards it, a hold stops the
vehicle (tests/retask_checks.py, as over the control socket); a point inside an obstacle, an
unknown vehicle and a malformed payload are refused with the reason and change nothing.
"""

from __future__ import annotations

import asyncio
import json
import math
import ssl
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiomqtt
import numpy as np
import pytest

from companion.flightlog import read_flight_log
from companion.geodesy import EnuFrame
from companion.swarm.codec import decode_state
from tests.configs import ORIGIN
from tests.mosquitto_fixture import HOST, OPERATOR, Mosquitto, make_pki
from tests.retask_checks import check_goto_turns_left, check_hold_stops, retasks
from tests.swarm_flight import ROOT, Flight

pytestmark = [pytest.mark.swarm, pytest.mark.integration]

# sysid: (start ENU, goal ENU, depart_after_s): a long leg east, an obstacle behind it.
VEHICLES = {1: ((0.0, 0.0), (700.0, 0.0), 0.0)}
OBSTACLES = [((-300.0, 0.0), 30.0)]
CRUISE_TIMEOUT_S = 40.0  # take-off (~10 s) and speeding up towards the far goal
CLI_TIMEOUT_S = 30.0
STATE_TIMEOUT_S = 5.0


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Mosquitto]:
    with Mosquitto(tmp_path / "broker", make_pki(tmp_path / "pki")) as b:
        yield b


def ground_station_file(b: Mosquitto, tmp: Path) -> Path:
    """A ground station's file: only [swarm], with the operator's credentials."""
    p = tmp / "ground.toml"
    p.write_text(f"""
[swarm]
broker_host = "{HOST}"
broker_port = {b.port}
ca_file = "{b.pki.ca_crt}"
credentials_file = "{b.credentials_file(OPERATOR)}"
swarm_name = "{b.topics.swarm}"
topic_prefix = "{b.topics.prefix}"
""")
    return p


async def companion(*args: str) -> tuple[int, str, str]:
    """Run a `companion` client command; (exit status, stdout, stderr)."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion", *args, cwd=ROOT,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    async with asyncio.timeout(CLI_TIMEOUT_S):
        out, err = await proc.communicate()
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


def operator(b: Mosquitto) -> aiomqtt.Client:
    ctx = ssl.create_default_context(cafile=str(b.pki.ca_crt))
    return aiomqtt.Client(HOST, b.port, username=OPERATOR, password=b.password(OPERATOR),
                          tls_context=ctx, timeout=5, protocol=aiomqtt.ProtocolVersion.V5)


async def published_goal(b: Mosquitto, sysid: int) -> list[float]:
    """The goal (ENU m) in the vehicle's next state on the broker, as an operator reads it."""
    frame = EnuFrame(ORIGIN)
    async with operator(b) as c:
        await c.subscribe(b.topics.state(sysid))
        async with asyncio.timeout(STATE_TIMEOUT_S):
            async for m in c.messages:
                assert isinstance(m.payload, bytes)
                g = decode_state(m.payload).goal
                enu = frame.from_geodetic(np.array(g.lat_deg), np.array(g.lon_deg),
                                          np.array(g.alt_m))
                return [round(float(x), 1) for x in enu]
    raise AssertionError("no state")


async def raw_command(b: Mosquitto, sysid: int, payload: bytes) -> dict[str, Any]:
    """Publish ``payload`` on the command topic as the operator; the first result."""
    async with operator(b) as c:
        await c.subscribe(b.topics.result(sysid), qos=1)
        await c.publish(b.topics.command(sysid), payload, qos=1)
        async with asyncio.timeout(STATE_TIMEOUT_S):
            async for m in c.messages:
                assert isinstance(m.payload, bytes)
                ans: dict[str, Any] = json.loads(m.payload)
                return ans
    raise AssertionError("no result")


def records(f: Flight) -> list[dict[str, Any]]:
    return list(read_flight_log(f.log(1))) if f.log(1).exists() else []


def cruising_east(f: Flight) -> bool:
    steps = [r for r in records(f) if r["type"] == "step" and r["vehicles"][0]["cmd"]]
    if not steps:
        return False
    v = steps[-1]["vehicles"][0]
    return math.hypot(v["cmd"][0], v["cmd"][1]) > 5.0 and abs(v["cmd"][1]) < 0.5 \
        and v["pos"][2] > 5.0


async def test_mqtt_goto_hold_and_refusals_on_a_flying_swarm_vehicle(tmp_path: Path,
                                                                     broker: Mosquitto) -> None:
    ground = str(ground_station_file(broker, tmp_path))
    # The default planner, as the control-socket test flies (tests/test_e2e_retask.py).
    f = Flight(tmp_path, broker, VEHICLES, OBSTACLES, planner={})
    await f.start()
    try:
        await f.until(lambda: cruising_east(f), CRUISE_TIMEOUT_S, "cruising east")
        assert await published_goal(broker, 1) == [700.0, 0.0, 10.0]
        # Refused, with the reason; nothing changes.
        rc, _, err = await companion("goto", "--mqtt", "--config", ground, "--vehicle", "1",
                                     "-300", "10", "10")
        assert rc == 1 and "inside an obstacle" in err, err
        rc, _, err = await companion("goto", "--mqtt", "--config", ground, "--vehicle", "9",
                                     "10", "10", "10")
        assert rc == 1 and err.strip() == (
            "companion: no answer from vehicle 9 on companion/test/vehicle/9/result within 5 s: "
            "no daemon has announced it on this broker"), err
        ans = await raw_command(broker, 1, b'{"command":"goto","east_m":NaN,"north_m":0,"up_m":10}')
        assert ans["ok"] is False and ans["error"].startswith("not_json: "), ans
        assert await published_goal(broker, 1) == [700.0, 0.0, 10.0]
        # goto: ahead and to the left (within the planner's brake angle: it turns at once).
        rc, out, err = await companion("goto", "--mqtt", "--config", ground, "--vehicle", "1",
                                       "600", "300", "10")
        assert rc == 0 and out.strip() == "sysid 1: goal [600.0, 300.0, 10.0] (leg 1/1)", err
        assert await published_goal(broker, 1) == [600.0, 300.0, 10.0]
        await asyncio.sleep(4.0)
        rc, out, err = await companion("hold", "--mqtt", "--config", ground, "--vehicle", "1")
        assert rc == 0 and out.startswith("sysid 1: holding at"), err
        await asyncio.sleep(8.0)
    finally:
        codes = await f.stop()
    log = f.stderr("d1")
    assert codes["d1"] == 0, log
    recs = records(f)
    done = retasks(recs)
    assert done == ["goto [600.0, 300.0, 10.0]", done[1]] and done[1].startswith("hold at"), done
    check_goto_turns_left(recs)
    check_hold_stops(recs)
    # One log line per command; the malformed one counted, without a traceback.
    assert "MQTT goto id" in log and "not carried out: refused: point 1" in log
    assert "MQTT command refused (not_json, 1 so far)" in log and "Traceback" not in log
