"""Integration tier: a real sitl-stub process over loopback UDP/TCP, a pymavlink client."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from companion.config import GeoPoint
from sitl_stub.truth import read_truth_log
from tests.configs import header, udpout, vehicle
from tests.stub_process import StubProcess, free_consecutive_udp_ports, free_udp_ports, write

M = mavutil.mavlink
FAST = ["--position-estimate-s", "1", "--takeoff-ready-s", "2"]
pytestmark = pytest.mark.integration
TEXTS: list[str] = []  # STATUSTEXTs seen while waiting for acks
SITE = GeoPoint(47.0, 8.0, 400.0)


def connect(port: int, kind: str = "udpout") -> Any:
    conn = mavutil.mavlink_connection(f"{kind}:127.0.0.1:{port}", source_system=255,
                                      source_component=190)
    conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    hb = conn.wait_heartbeat(timeout=5)
    assert hb is not None
    # ArduCopter's SRn_* defaults stream nothing but HEARTBEAT: ask for positions (every
    # system on the link, as ground stations do) and status at 10 Hz.
    for stream in (M.MAV_DATA_STREAM_POSITION, M.MAV_DATA_STREAM_EXTENDED_STATUS):
        conn.mav.request_data_stream_send(0, 0, stream, 10, 1)
    return conn


def command(conn: Any, cmd: int, *params: float, target: int | None = None) -> int | None:
    p = [*params, *([0.0] * (7 - len(params)))]
    tgt = conn.target_system if target is None else target
    conn.mav.command_long_send(tgt, 1, cmd, 0, *p)
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        m = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
        if m is not None and m.get_type() == "STATUSTEXT":
            TEXTS.append(m.text)
        elif m is not None and m.command == cmd:
            return int(m.result)
    return None


def until_accepted(conn: Any, cmd: int, *params: float, within_s: float = 8.0) -> float:
    """Retry a command until ACCEPTED (the robust client pattern); return the time it took."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < within_s:
        if command(conn, cmd, *params) == M.MAV_RESULT_ACCEPTED:
            return time.monotonic() - t0
        time.sleep(0.3)
    raise AssertionError(f"command {cmd} never accepted")


def test_arducopter_sequence_over_udp(tmp_path: Path) -> None:
    port = free_udp_ports(1)[0]
    truth = tmp_path / "truth.jsonl"
    args = ["--vehicles", "1", "--base-port", str(port), "--truth-log", str(truth), *FAST]
    with StubProcess(args) as stub:
        assert stub.ready_lines == [f"vehicle 1 listening on udp 127.0.0.1:{port}"]
        conn = connect(port)
        assert conn.target_system == 1
        # Arming before the estimate: refused with 4 and the ArduPilot text.
        TEXTS.clear()
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        assert "Arm: Need Position Estimate" in TEXTS
        assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
        until_accepted(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        until_accepted(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
        time.sleep(3.5)
        t_start = time.monotonic()
        while time.monotonic() - t_start < 4.0:  # 4 m/s north-east at 10 Hz
            conn.mav.set_position_target_local_ned_send(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, 2.828, 2.828, 0, 0, 0, 0, 0, 0)
            time.sleep(0.1)
        time.sleep(3.0 + 3.2)
        while conn.recv_match(blocking=False) is not None:
            pass  # drain what queued up while we slept
        gpi = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=1)
        assert stub.stop() == 0
    tr = read_truth_log(truth)[1]
    speed = tr.speed_h()
    fast = speed > 3.6
    assert fast.any()
    cruise = np.nonzero(fast)[0]
    # After the acceleration phase: speed and direction within 10 % of the command.
    seg = slice(cruise[0], cruise[-1])
    v = tr.vel[seg]
    assert np.all(np.abs(speed[seg] - 4.0) < 0.4)
    heading = np.degrees(np.arctan2(v[:, 0], v[:, 1]))
    assert np.all(np.abs(heading - 45.0) < 6.0)
    assert np.ptp(tr.enu[seg, 2]) < 0.05  # altitude held
    # It stopped by itself after the 3 s GUID_TIMEOUT, and is hovering now.
    assert speed[-1] < 0.2 and tr.armed[-1] and tr.mode[-1] == "GUIDED"
    assert tr.enu[-1, 2] == pytest.approx(3.0, abs=0.1)
    assert gpi is not None and gpi.relative_alt == pytest.approx(3000, abs=150)


def test_config_file_links_shared_socket_tcp_and_ignored_targets(tmp_path: Path) -> None:
    shared, solo_in = free_udp_ports(2)
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{solo_in}", source_system=254)
    tcp_port = free_udp_ports(1)[0]
    cfg = write(tmp_path / "s.toml", header(origin=SITE, stub={"position_estimate_s": 0.5,
                                                                "takeoff_ready_s": 0.5})
                + vehicle(1, udpout(shared), start=(10.0, 20.0), goal=(100.0, 0.0))
                + vehicle(2, udpout(shared), start=(-10.0, 20.0), goal=(100.0, 0.0))
                + vehicle(3, f"udpin:0.0.0.0:{solo_in}", goal=(0.0, 0.0))
                + vehicle(4, f"tcp:127.0.0.1:{tcp_port}", goal=(0.0, 0.0)))
    with StubProcess(["--config", str(cfg)], n_vehicles=4) as stub:
        assert f"vehicle 3 sending to udp 127.0.0.1:{solo_in}" in stub.ready_lines
        conn = connect(shared)
        seen: dict[int, Any] = {}
        deadline = time.monotonic() + 3
        while len(seen) < 2 and time.monotonic() < deadline:
            m = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.5)
            if m is not None and m.lat != 0:
                seen[m.get_srcSystem()] = m
        assert set(seen) == {1, 2}
        # Start positions east/north of the origin: vehicle 1 is 20 m east of vehicle 2.
        dlon = (seen[1].lon - seen[2].lon) * 1e-7
        assert dlon * 111320 * np.cos(np.radians(47.0)) == pytest.approx(20.0, abs=0.5)
        assert seen[1].lat == seen[2].lat and seen[1].alt == 400_000
        # A command for system 2 only changes system 2.
        assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 5, target=2) == M.MAV_RESULT_ACCEPTED
        modes: dict[int, int] = {}
        deadline = time.monotonic() + 2.5
        while len(modes) < 2 and time.monotonic() < deadline:
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcSystem() in (1, 2):
                modes[hb.get_srcSystem()] = hb.custom_mode
        assert modes == {1: 0, 2: 5}
        hb3 = listener.wait_heartbeat(timeout=3)  # udpin: the stub pushes to us
        assert hb3 is not None and hb3.get_srcSystem() == 3
        tcp = mavutil.mavlink_connection(f"tcp:127.0.0.1:{tcp_port}", source_system=253)
        hb4 = tcp.wait_heartbeat(timeout=3)
        assert hb4 is not None and hb4.get_srcSystem() == 4
        assert stub.stop() == 0


def test_user_mistakes_exit_78_without_traceback(tmp_path: Path) -> None:
    bad = write(tmp_path / "bad.toml", """
[[vehicle]]
system_id = 1
goal = { east_m = 1.0, north_m = 0.0 }
[stub]
telemetry_rate_hz = -3
""")
    for args in (["--config", str(bad)], ["--vehicles", "2", "--home", "nope"],
                 ["--vehicles", "1", "--loss-in-pct", "150"],
                 ["--vehicles", "1", "--signing-key-file", str(tmp_path / "missing")]):
        r = subprocess.run([sys.executable, "-m", "sitl_stub", *args], capture_output=True,
                           text=True, timeout=20, check=False)
        assert r.returncode == 78, (args, r.stderr)
        assert "Traceback" not in r.stderr and r.stderr.strip()
    r = subprocess.run([sys.executable, "-m", "sitl_stub", "--config", str(bad)],
                       capture_output=True, text=True, timeout=20, check=False)
    assert any("stub.telemetry_rate_hz" in ln for ln in r.stderr.splitlines())
    nolink = write(tmp_path / "nolink.toml", bad.read_text().replace("-3", "10"))
    r = subprocess.run([sys.executable, "-m", "sitl_stub", "--config", str(nolink)],
                       capture_output=True, text=True, timeout=20, check=False)
    assert r.returncode == 78
    want = f"{nolink}: vehicle[0].link: sitl-stub needs a link to serve"
    assert r.stderr.strip().splitlines() == [want]


def test_sigterm_flushes_truth_and_many_vehicles_stream(tmp_path: Path) -> None:
    n = 6
    base = free_consecutive_udp_ports(n)
    truth = tmp_path / "t.jsonl"
    with StubProcess(["--vehicles", str(n), "--base-port", str(base), "--truth-log", str(truth),
                      "--seed", "3", "--loss-out-pct", "20"], n_vehicles=n) as stub:
        conn = connect(base + n - 1)
        assert conn.target_system == n
        t0 = time.monotonic()
        count = 0
        while time.monotonic() - t0 < 2.0:
            if conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.3):
                count += 1
        assert 10 <= count <= 19  # 10 Hz with 20 % outbound loss
        assert stub.stop() == 0
    tracks = read_truth_log(truth)
    assert sorted(tracks) == list(range(1, n + 1))
    t = tracks[1].t
    assert np.median(np.diff(t)) == pytest.approx(0.02, abs=0.003)  # every physics step
    assert np.allclose(tracks[2].enu[0], [5.0, 0.0, 0.0])  # 5 m grid


def test_truth_log_keeps_the_same_system_id_on_two_links_apart(tmp_path: Path) -> None:
    a, b = free_udp_ports(2)
    cfg = write(tmp_path / "s.toml", header(origin=SITE)
                + vehicle(1, udpout(a), start=(10.0, 0.0), goal=(100.0, 0.0))
                + vehicle(1, udpout(b), start=(-10.0, 0.0), goal=(100.0, 0.0)))
    truth = tmp_path / "t.jsonl"
    with StubProcess(["--config", str(cfg), "--truth-log", str(truth)], n_vehicles=2) as stub:
        time.sleep(0.5)
        assert stub.stop() == 0
    tracks = read_truth_log(truth)
    assert sorted(tracks) == [1, 257]  # the daemon's vehicle ids for this config
    assert tracks[1].sysid == tracks[257].sysid == 1
    assert np.allclose(tracks[1].enu[0], [10.0, 0.0, 0.0])
    assert np.allclose(tracks[257].enu[0], [-10.0, 0.0, 0.0])
