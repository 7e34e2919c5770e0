"""Cells against real Mosquitto: the ACL confines each aircraft to its own sysid in every cell,
a SwarmClient's cell subscriptions follow its vehicle with no gap, and two bridged brokers
forward exactly the cells along their common edge (TLS and a password on the bridge)."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Iterator
from pathlib import Path

import aiomqtt
import pytest

from companion.config import PlannerConfig, SwarmConfig
from companion.swarm.bridge import edge_for
from companion.swarm.cells import CellGrid, CellView
from companion.swarm.client import SwarmClient
from companion.swarm.codec import encode_state
from tests.mosquitto_fixture import TOPICS, Mosquitto, bridged_pair, make_pki, wait_bridged
from tests.test_swarm_broker import raw_client, settings, state

pytestmark = pytest.mark.swarm

GRID = CellGrid(200.0)
DELIVERY_S = 1.5
# The view (175 m) leads the neighbour (90 m ahead) by 85 m, 8.5 ticks of 10 m: at 0.2 s a tick
# a new cell's SUBSCRIBE has 1.7 s to be acknowledged before the neighbour publishes in it (on
# a loaded two-core machine 0.85 s was not always enough; at 10 m/s a real vehicle gives 8.5 s).
TICK_S = 0.2
FIRST_VIEW_S = 10.0
POLL_S = 0.02


@pytest.fixture(scope="module")
def broker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Mosquitto]:
    d = tmp_path_factory.mktemp("mqtt-cells")
    with Mosquitto(d / "broker", make_pki(d / "pki"), debug_log=True) as b:
        yield b


async def collect(c: aiomqtt.Client, into: list[str]) -> None:
    async for m in c.messages:
        into.append(m.topic.value)


async def test_acl_lets_a_vehicle_publish_only_its_own_sysid_in_any_cell(broker: Mosquitto) -> None:
    got: list[str] = []
    async with raw_client(broker, "ground") as sub:
        await sub.subscribe(TOPICS.all_cell_states())
        task = asyncio.create_task(collect(sub, got))
        try:
            async with raw_client(broker, "vehicle1") as v1:
                for cell in ((0, 0), (-5, 17), (123, -4)):
                    await v1.publish(TOPICS.cell_state(cell, 1), encode_state(state(1, 1)), qos=1)
                # Another's sysid, in any cell, and a malformed cell topic: dropped by the broker.
                await v1.publish(TOPICS.cell_state((0, 0), 2), encode_state(state(2, 1)), qos=1)
                await v1.publish(f"{TOPICS.cell_base}/0/0/1/status", b"online", qos=1)
                await v1.publish(f"{TOPICS.cell_base}/0/0/1/state/x", b"{}", qos=1)
            async with raw_client(broker, "ground") as g:  # read-only: may not write a cell
                await g.publish(TOPICS.cell_state((0, 0), 1), encode_state(state(1, 2)), qos=1)
            await asyncio.sleep(DELIVERY_S)  # the three allowed ones arrive well within this
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
    assert sorted(got) == sorted(TOPICS.cell_state(c, 1) for c in ((0, 0), (-5, 17), (123, -4)))
    assert broker.log_text().count("Denied PUBLISH") >= 4


async def test_cell_subscriptions_follow_the_vehicle_with_no_gap(broker: Mosquitto) -> None:
    """A receiver flying east 10 m a tick across cell edges hears a neighbour that stays within
    100 m of it in every tick; a vehicle 1 km away is never delivered."""
    got: list[tuple[str, float]] = []
    view = CellView(GRID, 175.0)
    rx = SwarmClient(settings(broker, "vehicle3"), TOPICS, [3],
                     lambda t, p, now: got.append((t, now)), cells=view)
    far: list[str] = []
    async with raw_client(broker, "vehicle4") as v4, raw_client(broker, "vehicle5") as v5, rx:
        await rx.wait_subscribed()
        e, seq = -150.0, 0
        # The first position starts the cell subscriptions: what is published before the broker
        # acknowledged them is not a gap in following, so the neighbour starts once they are.
        rx.follow([(e, 10.0)])
        for _ in range(round(FIRST_VIEW_S / POLL_S)):  # a view polled, no event to wait on
            if not view.plan([(e, 10.0)]).add:
                break
            await asyncio.sleep(POLL_S)
        assert not view.plan([(e, 10.0)]).add, f"first view not acknowledged in {FIRST_VIEW_S} s"
        while e < 450.0:  # 60 ticks, 10 m each: crosses the edges at x = 0 and x = 200
            rx.follow([(e, 10.0)])
            seq += 1
            near = (e + 90.0, 10.0)  # the neighbour, 90 m ahead, crosses edges before us
            await v4.publish(TOPICS.cell_state(GRID.cell(*near), 4),
                             encode_state(state(4, seq)), qos=0)
            await v5.publish(TOPICS.cell_state(GRID.cell(e + 1000.0, 10.0), 5),
                             encode_state(state(5, seq)), qos=0)
            far.append(TOPICS.cell_state(GRID.cell(e + 1000.0, 10.0), 5))
            await asyncio.sleep(TICK_S)
            e += 10.0
        await asyncio.sleep(0.5)
        changes = view.changes
    fours = [t for t, _ in got if t.endswith("/4/state")]
    assert len(fours) == seq, f"{seq - len(fours)} of {seq} states of the neighbour missed"
    assert not [t for t, _ in got if t.endswith("/5/state")]
    assert changes >= 6  # the view moved: new columns subscribed, old ones dropped


async def test_bridged_brokers_forward_the_edge_cells_only(tmp_path: Path) -> None:
    edge = edge_for(PlannerConfig(), SwarmConfig(cells=True), "east", 0.0)
    low, high = bridged_pair(tmp_path, make_pki(tmp_path / "pki"), edge)
    with high, low:
        wait_bridged(high)
        got_high: list[str] = []
        got_low: list[str] = []
        async with raw_client(high, "vehicle2") as h, raw_client(low, "vehicle1") as lo:
            await h.subscribe(TOPICS.all_cell_states())
            await lo.subscribe(TOPICS.all_cell_states())
            th = asyncio.create_task(collect(h, got_high))
            tl = asyncio.create_task(collect(lo, got_low))
            try:
                async with raw_client(low, "vehicle3") as a, raw_client(high, "vehicle4") as b:
                    deadline = time.monotonic() + 10.0
                    while not got_high and time.monotonic() < deadline:  # the bridge subscribes
                        await a.publish(TOPICS.cell_state((-1, 0), 3), encode_state(state(3, 1)))
                        await asyncio.sleep(0.1)
                    await asyncio.sleep(0.3)
                    got_high.clear()
                    got_low.clear()
                    # An aircraft may publish in the band on the other side of the edge too.
                    for cx, seq in ((-1, 2), (-2, 3), (0, 4), (1, 5)):
                        await a.publish(TOPICS.cell_state((cx, 5), 3), encode_state(state(3, seq)),
                                        qos=1)
                    for cx, seq in ((0, 2), (1, 3), (-1, 4), (-2, 5)):
                        await b.publish(TOPICS.cell_state((cx, -7), 4), encode_state(state(4, seq)),
                                        qos=1)
                    await asyncio.sleep(1.0)
            finally:
                for t in (th, tl):
                    t.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await t
    # The band (columns -1 and 0) crosses either way; columns -2 and 1 stay home.
    assert sorted(got_high) == sorted([TOPICS.cell_state((-1, 5), 3), TOPICS.cell_state((0, 5), 3)]
                                      + [TOPICS.cell_state((c, -7), 4) for c in (0, 1, -1, -2)])
    assert sorted(got_low) == sorted([TOPICS.cell_state((c, 5), 3) for c in (-1, -2, 0, 1)]
                                     + [TOPICS.cell_state((0, -7), 4), TOPICS.cell_state((-1, -7), 4)])
    # (each exactly once: nothing comes back over the bridge)
