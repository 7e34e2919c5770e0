"""`companion run` as a real process: sd_notify READY/WATCHDOG, SIGHUP reload, SIGTERM brake."""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import sys
from collections.abc import AsyncIterator, Mapping
from pathlib import Path

import pytest

from companion.flightlog import read_flight_log
from tests.configs import ORIGIN, PLANNER, TomlValue, header, udpout, vehicle
from tests.fakecopter import GUIDED, FakeCopter, UdpFakeCopter, serve
from tests.test_daemon_loop import wait_for

pytestmark = pytest.mark.integration


def config_text(port: int, goal_north: float, tmp: Path,
                keys: Mapping[str, TomlValue] | None = None) -> str:
    """Vehicle 1 on ``port`` flying to ``goal_north``, with ``keys`` in its [[vehicle]] block."""
    return (header(planner=PLANNER, daemon={"flight_log": tmp / "flight.jsonl"})
            + vehicle(1, udpout(port), keys=keys, goal=(0.0, goal_north, 10.0)))


class NotifySocket:
    """A NOTIFY_SOCKET like systemd's: collects every datagram."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.setblocking(False)
        self.messages: list[str] = []

    def poll(self) -> list[str]:
        while True:
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except BlockingIOError:
                return self.messages

    def seen(self, text: str) -> bool:
        return any(text in m.split("\n") for m in self.poll())


@pytest.fixture
async def copter() -> AsyncIterator[tuple[FakeCopter, UdpFakeCopter, int]]:
    c = FakeCopter(1, ORIGIN, (0.0, 0.0, 10.0), mode=GUIDED, armed=True)
    proto, port = await serve(c)
    task = asyncio.create_task(proto.run())
    yield c, proto, port
    task.cancel()


@pytest.fixture
async def daemon_proc(tmp_path: Path, copter: tuple[FakeCopter, UdpFakeCopter, int]
                      ) -> AsyncIterator[tuple[asyncio.subprocess.Process, NotifySocket, Path]]:
    _, _, port = copter
    cfg = tmp_path / "c.toml"
    cfg.write_text(config_text(port, 60.0, tmp_path))
    ns = NotifySocket(tmp_path / "notify")
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify"), WATCHDOG_USEC="1000000",
               JOURNAL_STREAM="8:1234")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion", "run", "--config", str(cfg), env=env,
        stderr=asyncio.subprocess.PIPE)
    yield proc, ns, cfg
    if proc.returncode is None:
        proc.kill()
        await proc.wait()


async def test_notify_reload_and_sigterm(
    tmp_path: Path,
    copter: tuple[FakeCopter, UdpFakeCopter, int],
    daemon_proc: tuple[asyncio.subprocess.Process, NotifySocket, Path],
) -> None:
    c, _, port = copter
    proc, ns, cfg = daemon_proc
    await wait_for(lambda: ns.seen("READY=1"), 10.0)
    await wait_for(lambda: ns.seen("WATCHDOG=1"), 5.0)
    await wait_for(lambda: c.pos[1] > 10.0, 10.0)  # flying north
    assert any(m.startswith("STATUS=") or "\nSTATUS=" in m for m in ns.poll())

    # A broken file is refused; the old goal keeps flying.
    cfg.write_text("this is = = not toml")
    assert proc.pid
    os.kill(proc.pid, signal.SIGHUP)
    await asyncio.sleep(1.0)
    assert proc.returncode is None
    y = c.pos[1]
    await asyncio.sleep(0.5)
    assert c.pos[1] > y  # still going north

    # A changed goal changes the flight: turn south.
    cfg.write_text(config_text(port, -30.0, tmp_path))
    os.kill(proc.pid, signal.SIGHUP)
    await wait_for(lambda: c.setpoints[-1].vx < -1.0, 10.0)

    # SIGTERM: zero setpoint, exit 0 within 2 s.
    n_before = len(c.setpoints)
    proc.send_signal(signal.SIGTERM)
    async with asyncio.timeout(2.0):
        rc = await proc.wait()
    assert rc == 0
    await asyncio.sleep(0.1)
    last = c.setpoints[-1]
    assert len(c.setpoints) > n_before
    assert (last.vx, last.vy, last.vz) == (0.0, 0.0, 0.0)
    assert proc.stderr is not None
    err = (await proc.stderr.read()).decode()
    assert "reload refused" in err and "config reloaded" in err
    assert all(line.startswith("<") for line in err.splitlines() if line)  # journald levels
    events = [r for r in read_flight_log(tmp_path / "flight.jsonl") if r["type"] == "event"]
    reloads = [r["detail"]["ok"] for r in events if r["event"] == "reload"]
    assert reloads == [False, True]
    assert math.isfinite(c.pos[1])


async def test_bad_config_exits_78(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[[vehicle]]\nsystem_id = 0\n")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion", "run", "--config", str(cfg),
        stderr=asyncio.subprocess.PIPE)
    async with asyncio.timeout(20.0):
        assert await proc.wait() == 78


async def test_loose_key_file_is_refused(tmp_path: Path) -> None:
    key = tmp_path / "key"
    key.write_bytes(bytes(32))
    key.chmod(0o644)
    cfg = tmp_path / "c.toml"
    cfg.write_text(config_text(
        14550, 10.0, tmp_path, keys={"signing_key_file": key, "signing_required": True}))
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion", "run", "--config", str(cfg),
        stderr=asyncio.subprocess.PIPE)
    async with asyncio.timeout(20.0):
        assert await proc.wait() == 78
    assert proc.stderr is not None
    err = (await proc.stderr.read()).decode()
    assert "chmod 0600" in err and "0000" not in err


def test_notifier_never_blocks_and_supports_abstract_names(tmp_path: Path) -> None:
    from companion.sdnotify import Notifier

    rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    rx.bind(str(tmp_path / "n"))
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "n"), "WATCHDOG_USEC": "4000000"})
    assert n.watchdog_interval_s == 2.0
    for _ in range(1000):  # far more than the receiver queue holds: dropped, not blocked
        n.notify("WATCHDOG=1")
    assert rx.recv(100) == b"WATCHDOG=1"
    name = f"companion-test-{os.getpid()}"
    ab = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    ab.bind("\0" + name)
    assert Notifier({"NOTIFY_SOCKET": "@" + name}).notify("READY=1", "STATUS=x")
    assert ab.recv(100) == b"READY=1\nSTATUS=x"
    assert not Notifier({}).notify("READY=1")
