"""Two swarm nodes through a real Mosquitto: neighbours reach the planner, Algorithm 1 picks one
to yield on both sides, a killed broker brakes them, a restarted one releases the brake."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import numpy as np
import pytest

from companion.config import Config, parse_config
from companion.planner import FleetInput, Planner, PlanOutput
from companion.planner import Obstacles as Obs
from companion.swarm.node import SwarmNode, own_rows
from companion.swarm.security import broker_settings
from tests.mosquitto_fixture import Mosquitto, make_pki

pytestmark = pytest.mark.swarm


def config(b: Mosquitto, sysid: int, tmp: Path) -> Config:
    cred = b.credentials_file(f"vehicle{sysid}")
    text = f"""
[origin]
lat_deg = 47.0
lon_deg = 8.0
alt_m = 500.0
[swarm]
enabled = true
broker_host = "127.0.0.1"
broker_port = {b.port}
ca_file = "{b.pki.ca_crt}"
credentials_file = "{cred}"
swarm_name = "{b.topics.swarm}"
topic_prefix = "{b.topics.prefix}"
state_stale_s = 0.5
brake_after_s = 1.0
[[vehicle]]
system_id = {sysid}
goal = {{ east_m = 0.0, north_m = 0.0, up_m = 20.0 }}
"""
    p = tmp / f"v{sysid}.toml"
    p.write_text(text)
    return parse_config(text, str(p))


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Mosquitto]:
    with Mosquitto(tmp_path / "broker", make_pki(tmp_path / "pki")) as b:
        yield b


@contextlib.asynccontextmanager
async def running(node: SwarmNode) -> AsyncIterator[SwarmNode]:
    task = asyncio.create_task(node.run(), name="swarm")
    try:
        await asyncio.wait_for(node.client.wait_subscribed(), 10)
        yield node
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


# Head-on pair on the x axis, 100 m apart: inside each other's warning ring (15 + 100 m).
POS = {1: np.array([[-50.0, 0.0, 20.0]]), 2: np.array([[50.0, 0.0, 20.0]])}
VEL = {1: np.array([[5.0, 0.0, 0.0]]), 2: np.array([[-5.0, 0.0, 0.0]])}
GOAL = {1: np.array([[400.0, 0.0, 20.0]]), 2: np.array([[-400.0, 0.0, 20.0]])}
TRAVELLED = {1: 100.0, 2: 300.0}  # vehicle 1 flew less: it yields (Algorithm 1)


def own(sysid: int) -> FleetInput:
    return FleetInput(np.array([sysid], dtype=np.int64), POS[sysid], VEL[sysid], GOAL[sysid],
                      np.array([TRAVELLED[sysid]]), np.array([True]), np.zeros(1))


def tick(node: SwarmNode, planner: Planner, sysid: int) -> tuple[PlanOutput, np.ndarray]:
    inp, brake = node.plan_input(own(sysid), time.time())
    out = own_rows(planner.step(inp, 0.1), 1)
    node.publish([sysid], POS[sysid], VEL[sysid], GOAL[sysid], np.array([TRAVELLED[sysid]]),
                 ["braking" if brake[0] else "flying"], np.zeros(1))
    return out, brake


async def test_neighbours_feed_the_planner_and_brake_on_broker_loss(broker: Mosquitto,
                                                                    tmp_path: Path) -> None:
    cfgs = {i: config(broker, i, tmp_path) for i in (1, 2)}
    nodes = {i: SwarmNode(c, broker_settings(c)) for i, c in cfgs.items()}
    planners = {i: Planner(cfgs[i].planner, Obs.none()) for i in (1, 2)}
    async with running(nodes[1]), running(nodes[2]):
        await asyncio.wait_for(asyncio.gather(*(n.client.wait_connected() for n in nodes.values())), 10)
        outs: dict[int, PlanOutput] = {}
        for _ in range(10):  # 1 s at 10 Hz
            for i in (1, 2):
                outs[i], brake = tick(nodes[i], planners[i], i)
                assert not brake.any()
            await asyncio.sleep(0.1)
        for i, j in ((1, 2), (2, 1)):
            st = nodes[i].table.state(j)
            assert st is not None and st.travelled_m == TRAVELLED[j]
        # The same choice on both sides: only the shorter-travelled vehicle yields.
        assert outs[1].yielding[0] and not outs[2].yielding[0]
        assert nodes[1].validator.rejected == {} and nodes[2].validator.rejected == {}

        broker.kill()
        t_kill = time.monotonic()
        braked_at: float | None = None
        while time.monotonic() - t_kill < 3.0:
            for i in (1, 2):
                _, brake = tick(nodes[i], planners[i], i)
                if brake.all() and i == 2 and braked_at is None:
                    braked_at = time.monotonic() - t_kill
            await asyncio.sleep(0.1)
        # brake_after_s = 1 s counts from the last state heard, which left up to one publish
        # period and one tick (0.1 s each) before the kill.
        assert braked_at is not None and 0.75 <= braked_at <= 1.6
        inp, brake = nodes[1].plan_input(own(1), time.time())
        assert brake[0] and not inp.controllable[0]  # type: ignore[index]
        assert inp.extra_radius_m[1] > 0.0  # type: ignore[index]  # stale neighbour grows

        broker.start()
        await asyncio.wait_for(asyncio.gather(*(n.client.wait_subscribed() for n in nodes.values())), 15)
        released = False
        for _ in range(30):
            briefly = [tick(nodes[i], planners[i], i)[1] for i in (1, 2)]
            if not any(b.any() for b in briefly):
                released = True
                break
            await asyncio.sleep(0.1)
        assert released
        assert nodes[1].client.failures >= 1
        assert "swarm up" in nodes[1].status_line()
