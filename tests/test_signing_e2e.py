"""MAVLink 2 signing end to end: real `sitl-stub` and `companion run` over loopback UDP.

- right key on both sides (``signing_required = true``): the vehicle takes off and flies to
  its goal (judged on the stub's truth log);
- wrong key on the daemon's side: the vehicle never arms or moves, and the daemon counts the
  stub's frames as ``sig_wrong_key`` (its final ``stopped:`` STATUS line on SIGTERM);
- replay, stub side: a legitimate signed sender (pymavlink ``MAVLink`` with the key) arms the
  vehicle through a recording UDP relay owned by the test, then disarms it; the recorded arm
  datagrams are replayed through the same relay (and once from another address) and the
  vehicle stays disarmed, while a freshly signed arm right after re-arms it. The stub exposes
  its rejection counters only in-process (``Vehicle.counters``), so it is judged by
  behaviour (HEARTBEAT and truth log). Without signing on both ends the same replay re-arms
  the vehicle and this test fails (checked by hand once).
- replay, daemon side: the daemon talks to the stub through a relay that records the stub's
  signed telemetry; 3 s of it replayed to the daemon from the relay (the address the daemon
  hears the vehicle from) is refused as ``sig_replayed``, one per replayed frame it reads.

A key file with mode 0644 (exit 78, one line, no traceback) is in test_config_run.py and
test_daemon_service.py.
"""

from __future__ import annotations

import asyncio
import math
import os
import re
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_stub.truth import read_truth_log
from tests.configs import STUB, header, udpout, vehicle
from tests.harness import Stack
from tests.stub_process import StubProcess, free_udp_ports
from tests.udp_relay import UdpRelay

pytestmark = pytest.mark.integration

GOAL_N = 60.0
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01, MAVLink 2 signing timestamps
REPLAY_SPAN_S = 3.0  # the recorded telemetry replayed to the daemon spans this long
RECORD_WAIT_S = 30.0  # for the daemon to start and that much telemetry to pass (loaded machine)
POLL_S = 0.1


def key_file(path: Path) -> Path:
    path.write_bytes(os.urandom(32))
    path.chmod(0o600)
    return path


def config(port: int, key: Path, tmp: Path) -> str:
    return (header(stub=STUB, daemon={"auto_takeoff": True, "takeoff_alt_m": 10.0,
                                      "exit_when_arrived": True, "flight_log": tmp / "flight.jsonl"})
            + vehicle(1, udpout(port), keys={"signing_key_file": key, "signing_required": True},
                      start=(0.0, 0.0, 0.0), goal=(0.0, GOAL_N, 10.0)))


STOPPED = re.compile(r"stopped: .*rejected (\d+) bad_crc (\d+) bad_sig (\d+)")
DAEMON_START_S = 30.0  # to "links open" (interpreter start-up on a loaded machine)


async def run_pair(tmp: Path, daemon_key: Path, stub_key: Path, *, until_exit_s: float | None,
                   run_for_s: float = 0.0) -> tuple[int, str]:
    """Stub and daemon; wait for the daemon to exit (``until_exit_s``) or SIGTERM it after
    ``run_for_s``. Returns the daemon's exit status and stderr."""
    port = free_udp_ports(1)[0]
    with Stack(tmp) as stack:
        stack.write("stub.toml", config(port, stub_key, tmp))
        daemon_cfg = stack.write("daemon.toml", config(port, daemon_key, tmp))
        await asyncio.to_thread(stack.start_stub, 1)
        daemon = stack.start_daemon(cfg=daemon_cfg)
        if until_exit_s is None:
            # Timed from the daemon's open links: a busy machine may take seconds to start
            # the interpreter, and a SIGTERM before the handlers are set is no clean stop.
            await asyncio.to_thread(stack.wait_daemon_log, "links open:", 1, DAEMON_START_S)
            await asyncio.sleep(run_for_s)
            daemon.terminate()
            timeout = 5.0
        else:
            timeout = until_exit_s
        rc = await asyncio.to_thread(daemon.wait, timeout)
        return rc, stack.daemon_log.read_text(errors="replace")


async def test_right_key_takes_off_and_flies(tmp_path: Path) -> None:
    key = key_file(tmp_path / "key")
    rc, err = await run_pair(tmp_path, key, key, until_exit_s=45.0)
    assert rc == 0, err[-2000:]
    m = STOPPED.search(err)
    assert m is not None, err[-2000:]
    assert int(m.group(3)) == 0  # bad_sig: every stub frame verified
    assert "Traceback" not in err
    track = read_truth_log(tmp_path / "truth.jsonl")[1]
    assert track.armed.any()
    assert track.enu[:, 2].max() > 8.0  # took off
    assert math.dist(track.enu[-1, :2], (0.0, GOAL_N)) < 5.0  # flew to the goal


async def test_wrong_key_on_the_daemon_never_flies_and_is_counted(tmp_path: Path) -> None:
    rc, err = await run_pair(tmp_path, key_file(tmp_path / "wrong"), key_file(tmp_path / "key"),
                             until_exit_s=None, run_for_s=6.0)  # readiness is 2 s
    assert rc == 0, err[-2000:]
    m = STOPPED.search(err)
    assert m is not None, err[-2000:]
    assert int(m.group(3)) > 0  # bad_sig
    wrong = re.search(r"sig_wrong_key=(\d+)", err)
    # ArduCopter's SRn_* defaults stream HEARTBEAT only (1 Hz) and the daemon's requests for
    # more are refused for their signature: every heartbeat of the ~6 s is counted.
    assert wrong is not None and int(wrong.group(1)) >= 4, err[-2000:]
    track = read_truth_log(tmp_path / "truth.jsonl")[1]
    assert track.t[-1] > 5.0
    assert not track.armed.any()
    assert np.abs(track.enu - track.enu[0]).max() < 1e-6


# --- replay through a recording relay --------------------------------------------------------


class Relay:
    """client <-> relay <-> stub over UDP; records every client datagram; can replay them."""

    def __init__(self, stub_port: int) -> None:
        self.stub = ("127.0.0.1", stub_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.addr = self.sock.getsockname()
        self.client: tuple[str, int] | None = None
        self.recorded: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if addr == self.stub:
                if self.client is not None:
                    self.sock.sendto(data, self.client)
            else:
                self.client = addr
                self.recorded.append(data)
                self.sock.sendto(data, self.stub)

    def replay(self, datagrams: list[bytes]) -> None:
        """Send recorded datagrams to the stub again, from the relay's own address."""
        for d in datagrams:
            self.sock.sendto(d, self.stub)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


class _Out:
    def __init__(self, sock: socket.socket, to: tuple[str, int]) -> None:
        self.sock, self.to = sock, to

    def write(self, buf: bytes) -> None:
        self.sock.sendto(bytes(buf), self.to)


class Client:
    """A legitimate signed ground station: pymavlink's MAVLink with the key, via the relay."""

    def __init__(self, key: bytes, relay: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(_Out(self.sock, relay), srcSystem=255, srcComponent=190)
        s = self.mav.signing
        s.secret_key = key
        s.sign_outgoing = True
        s.link_id = 1
        s.timestamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)
        self.armed: bool | None = None
        self.heartbeats = 0

    def poll(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                    self.heartbeats += 1
                    self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def arm(self, on: bool) -> None:
        self.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                   1.0 if on else 0.0, 0, 0, 0, 0, 0, 0)

    def guided(self) -> None:
        self.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                   mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 0, 0, 0, 0, 0)

    def until_armed(self, on: bool, timeout_s: float, send: bool = True) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if send:
                self.arm(on)
            self.poll(0.3)
            if self.armed is on:
                return True
        return False


def arm_commands(datagrams: list[bytes]) -> list[bytes]:
    """The recorded datagrams that carry COMMAND_LONG arm (param1 = 1)."""
    parser = mavlink.MAVLink(None)
    out = []
    for d in datagrams:
        for m in parser.parse_buffer(d) or []:
            if (m.get_type() == "COMMAND_LONG"
                    and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1.0):
                assert m.get_msgbuf()[2] & 1  # MAVLINK_IFLAG_SIGNED
                out.append(d)
    return out


def edges(t: Any, armed: Any) -> tuple[list[float], list[float]]:
    """Times of the arm (rising) and disarm (falling) edges of a truth track."""
    a = np.asarray(armed, dtype=bool).astype(int)
    d = np.diff(a)
    return t[1:][d > 0].tolist(), t[1:][d < 0].tolist()


def test_replayed_arm_through_a_relay_is_refused(tmp_path: Path) -> None:
    key = key_file(tmp_path / "key")
    port = free_udp_ports(1)[0]
    truth = tmp_path / "truth.jsonl"
    with StubProcess(["--vehicles", "1", "--base-port", str(port),
                      "--signing-key-file", str(key), "--position-estimate-s", "1.0",
                      "--takeoff-ready-s", "2.0", "--truth-log", str(truth)]) as stub:
        relay = Relay(port)
        try:
            c = Client(key.read_bytes(), relay.addr)
            c.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            c.poll(0.5)
            assert c.heartbeats > 0 and c.armed is False  # signed telemetry, verified
            c.guided()
            assert c.until_armed(True, 10.0)  # refused until the position estimate (1 s)
            assert c.until_armed(False, 5.0)
            replays = arm_commands(relay.recorded)
            assert replays
            for _ in range(3):  # the captured arm commands, replayed three times over 3 s
                relay.replay(replays)
                seen = c.heartbeats
                c.poll(1.3)
                assert c.heartbeats > seen  # the stub still talks to the relay: state is fresh
                assert c.armed is False
            # And from a new address: the stub keeps one codec per link (a MAVLink channel),
            # not per sender, so its replay window is the same (it now answers that address,
            # so this round is judged on the truth log only).
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
                for d in replays:
                    other.sendto(d, ("127.0.0.1", port))
                time.sleep(1.3)
            assert c.until_armed(True, 5.0)  # a freshly signed arm is still obeyed
        finally:
            relay.close()
        assert stub.stop() == 0
    track = read_truth_log(truth)[1]
    assert not track.armed[0]
    up, down = edges(track.t, track.armed)
    # Armed by the first command, disarmed, and armed again only by the fresh command after
    # the four replay rounds (>= 5.2 s later), not by a replayed one.
    assert len(up) == 2 and len(down) == 1, (up, down)
    assert up[0] < down[0] and up[1] - down[0] > 5.0, (up, down)


async def test_replayed_telemetry_to_the_daemon_is_refused(tmp_path: Path) -> None:
    key = key_file(tmp_path / "key")
    relay_port, stub_port = free_udp_ports(2)
    (tmp_path / "stub.toml").write_text(config(stub_port, key, tmp_path))
    (tmp_path / "daemon.toml").write_text(config(relay_port, key, tmp_path))
    loop = asyncio.get_running_loop()
    transport, relay = await loop.create_datagram_endpoint(
        lambda: UdpRelay(("127.0.0.1", stub_port)), local_addr=("127.0.0.1", relay_port))
    try:
        with Stack(tmp_path) as stack:
            await asyncio.to_thread(stack.start_stub, 1, cfg=tmp_path / "stub.toml", truth=False)
            daemon = stack.start_daemon(cfg=tmp_path / "daemon.toml")
            # Wait on the traffic, not the clock: the daemon's start-up is slower under load.
            deadline = loop.time() + RECORD_WAIT_S
            while not (relay.daemon is not None and relay.to_daemon
                       and relay.to_daemon[-1][0] - relay.to_daemon[0][0] > REPLAY_SPAN_S):
                assert loop.time() < deadline, (relay.daemon, len(relay.to_daemon))
                await asyncio.sleep(POLL_S)
            t0 = relay.to_daemon[0][0]
            old = [d for t, d in relay.to_daemon if t - t0 < REPLAY_SPAN_S]
            for d in old:  # from the relay's own socket: the address the daemon knows the stub by
                transport.sendto(d, relay.daemon)
                await asyncio.sleep(0.002)
            await asyncio.sleep(1.0)
            daemon.terminate()
            await asyncio.to_thread(daemon.wait, 10.0)
            assert daemon.returncode == 0
    finally:
        transport.close()
    err = stack.daemon_log.read_text(errors="replace")
    parser = mavlink.MAVLink(None)
    parser.signing.secret_key = key.read_bytes()
    gpi = sum(m.get_type() == "GLOBAL_POSITION_INT"
              for d in old for m in parser.parse_buffer(d) or [])
    assert gpi > 20  # 10 Hz for ~3 s
    replayed = re.search(r"stopped: .*sig_replayed=(\d+)", err)
    assert replayed is not None, err[-2000:]
    assert int(replayed.group(1)) >= gpi
    assert "sig_wrong_key" not in err and "Traceback" not in err
