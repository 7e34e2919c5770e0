"""Sharded swarm flights on real processes (one `companion run` per vehicle with ``cells = true``,
the stub, real Mosquitto): a head-on on a cell edge, a crossing on a cell corner, and two
aircraft on two bridged brokers meeting at their common edge. Judged on the stub's truth log:
only the vehicle with the shorter travelled distance yields and nobody enters a danger disk.
"""

from __future__ import annotations

import asyncio
import contextlib
import ssl
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import aiomqtt
import numpy as np
import pytest

from companion.config import PlannerConfig, SwarmConfig
from companion.swarm.bridge import edge_for
from tests.mosquitto_fixture import (
    HOST,
    TOPICS,
    Mosquitto,
    bridged_pair,
    make_pki,
    wait_bridged,
)
from tests.swarm_flight import Flight
from tests.test_swarm_flight import FIG5, check_arrived_and_safe

pytestmark = [pytest.mark.swarm, pytest.mark.integration]

CELLS = "cells = true\ncell_size_m = 200.0\n"  # cell edges on x = 0, y = 0 (and every 200 m)
# Head-on on reciprocal courses either side of the cell edge north = 0 (UAV 2 in row -1,
# UAV 3 in row 0, 35 m apart: outside mutual_yield_distance_m, so Algorithm 1 alone picks),
# meeting on the edge x = 0: UAV 3 departs 3 s later, has flown less and yields; UAV 2
# keeps its line. Each hears the other only through the neighbouring cell's topic.
HEAD_ON_EDGE = {
    2: ((-150.0, -17.5), (150.0, -17.5), 0.0),
    3: ((150.0, 17.5), (-150.0, 17.5), 3.0),
}


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Mosquitto]:
    with Mosquitto(tmp_path / "broker", make_pki(tmp_path / "pki")) as b:
        yield b


@contextlib.asynccontextmanager
async def watch_cells(b: Mosquitto, into: set[str]) -> AsyncIterator[None]:
    """Record every cell state topic seen on a broker (as the read-only ground user)."""
    ctx = ssl.create_default_context(cafile=str(b.pki.ca_crt))
    async with aiomqtt.Client(HOST, b.port, username="ground", password=b.password("ground"),
                              tls_context=ctx, timeout=5) as c:
        await c.subscribe(TOPICS.all_cell_states())
        await c.subscribe(TOPICS.all_states())

        async def pump() -> None:
            async for m in c.messages:
                into.add(m.topic.value)

        task = asyncio.create_task(pump())
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


async def fly(f: Flight) -> None:
    await f.start()
    try:
        await f.until(lambda: f.events(2, "yield") or f.events(3, "yield"), 60.0, "a yield")
        await f.until(f.all_arrived, 90.0, "every vehicle arrived")
    finally:
        codes = await f.stop()
    assert codes["d2"] == 0 and codes["d3"] == 0, (f.stderr("d2"), f.stderr("d3"))


def only_three_yields(f: Flight, straight_axis: int, line_m: float = 2.0) -> None:
    """Only UAV 3 yields (flight logs), UAV 2 stays within ``line_m`` of its line (truth)."""
    tracks = check_arrived_and_safe(f)  # arrived, never inside a danger disk
    a, b = tracks[2].enu, tracks[3].enu
    line2, line3 = f.vehicles[2][0][straight_axis], f.vehicles[3][0][straight_axis]
    dev2 = float(np.max(np.abs(a[a[:, 2] > 5.0, straight_axis] - line2)))
    dev3 = float(np.max(np.abs(b[b[:, 2] > 5.0, straight_axis] - line3)))
    assert dev2 < line_m, f"UAV 2 left its line by {dev2:.1f} m"
    assert dev3 > 5.0 and dev3 > 3.0 * dev2, (dev2, dev3)
    assert f.events(3, "yield") and not f.events(2, "yield")


def cells_of(topics: set[str], sysid: int) -> set[tuple[int, int]]:
    out = set()
    for t in topics:
        if t.startswith(TOPICS.cell_base + "/"):
            cell, sid = TOPICS.parse_cell(t)
            if sid == sysid:
                out.add(cell)
    return out


async def test_head_on_on_a_cell_edge(tmp_path: Path, broker: Mosquitto) -> None:
    seen: set[str] = set()
    f = Flight(tmp_path, broker, HEAD_ON_EDGE, [], swarm_extra=CELLS)
    async with watch_cells(broker, seen):
        await fly(f)
    only_three_yields(f, straight_axis=1)
    # Each crossed the edge x = 0 in its own row, and published only on cell topics.
    assert {c[0] for c in cells_of(seen, 2)} >= {-1, 0} and {c[1] for c in cells_of(seen, 2)} == {-1}
    assert {c[0] for c in cells_of(seen, 3)} >= {-1, 0} and 0 in {c[1] for c in cells_of(seen, 3)}
    assert not [t for t in seen if t.startswith(TOPICS.base)]


async def test_crossing_on_a_cell_corner(tmp_path: Path, broker: Mosquitto) -> None:
    seen: set[str] = set()
    f = Flight(tmp_path, broker, FIG5, [], swarm_extra=CELLS)  # paths cross at (0, 0)
    async with watch_cells(broker, seen):
        await fly(f)
    only_three_yields(f, straight_axis=1)
    assert cells_of(seen, 2) >= {(-1, 0), (0, 0)} or cells_of(seen, 2) >= {(-1, -1), (0, -1)}
    assert {c[1] for c in cells_of(seen, 3)} >= {-1, 0}


async def test_two_bridged_brokers_meeting_at_their_edge(tmp_path: Path) -> None:
    """UAV 2 on the west broker flies east across x = 0; UAV 3 on the east broker flies north
    along x = 0. Each knows the other only through the bridge."""
    edge = edge_for(PlannerConfig(), SwarmConfig(cells=True), "east", 0.0)
    west, east = bridged_pair(tmp_path / "brokers", make_pki(tmp_path / "pki"), edge)
    seen_west: set[str] = set()
    seen_east: set[str] = set()
    with east, west:
        wait_bridged(east)
        f = Flight(tmp_path, west, FIG5, [], swarm_extra=CELLS, brokers={2: west, 3: east})
        async with watch_cells(west, seen_west), watch_cells(east, seen_east):
            await fly(f)
    only_three_yields(f, straight_axis=1)
    # UAV 3's states reached the west broker only through the bridge, and UAV 2's the east.
    assert cells_of(seen_west, 3) and cells_of(seen_east, 2)
    assert "bridge-low" in east.log_text()
