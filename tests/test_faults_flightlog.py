"""Flight logs lose nothing on SIGTERM and at most the last second on SIGKILL (real process).

The daemon stamps each setpoint with time_boot_ms = ms since it started, the clock of the
flight log's ``t``, so what the vehicle received tells what the log must hold.
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.flightlog import read_flight_log
from tests.configs import ORIGIN
from tests.fakecopter import GUIDED, FakeCopter, serve
from tests.test_daemon_loop import wait_for
from tests.test_daemon_service import config_text

pytestmark = pytest.mark.integration
SIGKILL_LOSS_S = 1.0


async def fly_then(sig: int, tmp_path: Path) -> tuple[FakeCopter, int, Path]:
    c = FakeCopter(1, ORIGIN, (0.0, 0.0, 10.0), mode=GUIDED, armed=True)
    proto, port = await serve(c)
    task = asyncio.create_task(proto.run())
    cfg = tmp_path / "c.toml"
    cfg.write_text(config_text(port, 500.0, tmp_path))
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion", "run", "--config", str(cfg),
        stderr=asyncio.subprocess.DEVNULL)
    try:
        await wait_for(lambda: len(c.setpoints) > 25, 15.0)
        assert proc.pid
        os.kill(proc.pid, sig)
        async with asyncio.timeout(10.0):
            rc = await proc.wait()
        await asyncio.sleep(0.2)  # the last datagrams reach the copter
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        task.cancel()
    return c, rc, tmp_path / "flight.jsonl"


def steps(path: Path) -> list[float]:
    return [float(r["t"]) for r in read_flight_log(path) if r["type"] == "step"]


async def test_sigterm_loses_nothing(tmp_path: Path) -> None:
    c, rc, log = await fly_then(signal.SIGTERM, tmp_path)
    assert rc == 0
    recs = list(read_flight_log(log))
    logged = np.array(steps(log))
    sent = [m.time_boot_ms / 1000.0 for m in c.setpoints if abs(m.vx) + abs(m.vy) > 0.01]
    assert len(sent) > 25
    # time_boot_ms is truncated to whole ms: the step's t is at most 1 ms later.
    missing = [t for t in sent if not np.any((logged >= t - 1e-4) & (logged < t + 0.0011))]
    assert not missing, missing[:5]
    assert recs[-1].get("event") == "stop"


async def test_sigkill_loses_at_most_the_last_second_and_a_restart_keeps_it(
        tmp_path: Path) -> None:
    c, rc, log = await fly_then(signal.SIGKILL, tmp_path)
    assert rc == -signal.SIGKILL
    last_sent = c.setpoints[-1].time_boot_ms / 1000.0
    got = steps(log)
    assert got and got[-1] >= last_sent - SIGKILL_LOSS_S
    # Nothing is missing before the lost tail: one step per 100 ms tick.
    assert len(got) >= int((got[-1] - got[0]) * 10) - 1
    # A restart (systemd Restart=) keeps the killed run's log next to the new one.
    before = log.read_bytes()
    _c2, rc2, _ = await fly_then(signal.SIGTERM, tmp_path)
    assert rc2 == 0
    assert (tmp_path / "flight.jsonl.1").read_bytes() == before
