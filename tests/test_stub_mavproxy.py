"""A second outside client: MAVProxy, driven through its stdin, flies each personality."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import threading
import time
from pathlib import Path
from types import TracebackType

import pytest

from sitl_stub.truth import read_truth_log
from tests.stub_process import StubProcess, free_udp_ports

pytestmark = pytest.mark.integration
MAVPROXY = shutil.which("mavproxy.py") or "mavproxy.py"
STOP_TIMEOUT_S = 5.0
TRUTH_POLL_S = 0.2
HOME_AMSL_M = 584.0  # the stub's default home (ArduPilot's SITL home)


class MavProxy:
    """``with MavProxy(port, dir) as mp``: MAVProxy on udpout:127.0.0.1:port, lines kept."""

    def __init__(self, port: int, state_dir: Path) -> None:
        self.args = [MAVPROXY, f"--master=udpout:127.0.0.1:{port}", "--nowait",
                     f"--state-basedir={state_dir}"]
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self.proc: subprocess.Popen[str] | None = None

    def __enter__(self) -> MavProxy:
        # Interactive mode reads commands from stdin (--non-interactive ignores them).
        self.proc = subprocess.Popen(self.args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))
        threading.Thread(target=self._read, daemon=True).start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        # MAVProxy takes seconds to act on SIGTERM, and nothing of it is needed afterwards.
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(STOP_TIMEOUT_S)

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        t0 = time.monotonic()
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(f"{time.monotonic() - t0:6.2f} " + line.rstrip())

    def send(self, command: str) -> None:
        """One command line on MAVProxy's stdin."""
        assert self.proc is not None and self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = 5.0, since: int = 0) -> int:
        """Index of the first line from ``since`` matching ``pattern``; fails after the timeout."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                for k in range(since, len(self.lines)):
                    if rx.search(self.lines[k]):
                        return k
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} within {timeout_s} s:\n" + "\n".join(self.lines))

    def run(self, command: str, pattern: str, timeout_s: float = 5.0) -> int:
        """Send ``command`` and wait for ``pattern`` in what follows."""
        mark = len(self.lines)
        self.send(command)
        return self.expect(pattern, timeout_s, mark)


def until_truth(path: Path, axis: int, at_least_m: float, timeout_s: float = 10.0) -> None:
    """Wait until vehicle 1's true ENU ``axis`` has reached ``at_least_m`` (flushed each second).

    Waiting on the truth, not on the wall clock, keeps the flight's phases apart on a loaded machine.
    """
    deadline = time.monotonic() + timeout_s
    reached = float("nan")
    while time.monotonic() < deadline:
        tracks = read_truth_log(path) if path.exists() else {}
        if 1 in tracks and tracks[1].enu.size:
            reached = float(tracks[1].enu[:, axis].max())
            if reached >= at_least_m:
                return
        time.sleep(TRUTH_POLL_S)
    raise AssertionError(f"ENU axis {axis} reached {reached} m, not {at_least_m} m, in {timeout_s} s")


def stub_args(autopilot: str, tmp_path: Path) -> tuple[list[str], int, Path]:
    port = free_udp_ports(1)[0]
    truth = tmp_path / "truth.jsonl"
    return (["--vehicles", "1", "--base-port", str(port), "--autopilot", autopilot,
             "--truth-log", str(truth), "--position-estimate-s", "1", "--takeoff-ready-s", "2"],
            port, truth)


def test_mavproxy_flies_the_arducopter_personality(tmp_path: Path) -> None:
    args, port, truth = stub_args("ardupilot", tmp_path)
    with StubProcess(args) as stub, MavProxy(port, tmp_path / "mp") as mp:
        t0 = time.monotonic()
        mp.expect(r"online system 1", 10.0)
        # MAVFTP NAKs the parameter file at once: the PARAM_REQUEST_LIST fallback follows.
        mp.expect(r"Received \d+ parameters", 6.0)
        assert time.monotonic() - t0 < 8.0
        mp.run("mode GUIDED", r"Mode GUIDED")
        time.sleep(2.0)  # takeoff_ready_s
        mp.run("arm throttle", r"ARMED")
        mp.run("takeoff 2", r"NAV_TAKEOFF: ACCEPTED")
        until_truth(truth, 2, 1.9)
        mp.run("setspeed 3", r"DO_CHANGE_SPEED: ACCEPTED")
        mp.run("setyaw 90 30 0", r"CONDITION_YAW: ACCEPTED")
        mp.run("guided -35.3632160 149.165230 2", r"DO_REPOSITION: ACCEPTED")  # 5 m north
        until_truth(truth, 1, 4.8)
        mp.send("param set RTL_ALT 300")
        time.sleep(0.5)
        mp.run("param show RTL_ALT", r"RTL_ALT\s+300")
        mp.run("mode RTL", r"Mode RTL")
        until_truth(truth, 2, 2.9)  # climbs to RTL_ALT
        mp.run("mode LAND", r"Mode LAND")
        mp.expect(r"DISARMED", 15.0)  # touched down
        # The stream request (MAVProxy's REQUEST_DATA_STREAM ALL at 4 Hz) was answered.
        mp.expect(r"GPS lock", 5.0)
        assert not any("fence breach" in ln for ln in mp.lines)
        assert time.monotonic() - t0 < 45.0
        assert stub.stop() == 0
    tr = read_truth_log(truth)[1]
    assert "GUIDED" in tr.mode and "RTL" in tr.mode and not tr.armed[-1]
    up = tr.enu[:, 2]
    assert up.max() == pytest.approx(3.0, abs=0.2)  # RTL_ALT 300 cm, as set through MAVProxy
    assert tr.enu[:, 1].max() == pytest.approx(5.0, abs=0.4)  # the reposition
    # Disarmed at touchdown: within the landed height (5 cm), however soon the stub stopped after.
    assert tr.mode[-1] == "LAND" and 0.0 <= up[-1] <= 0.05


def test_mavproxy_flies_the_px4_personality(tmp_path: Path) -> None:
    args, port, truth = stub_args("px4", tmp_path)
    with StubProcess(args) as stub, MavProxy(port, tmp_path / "mp") as mp:
        t0 = time.monotonic()
        mp.expect(r"online system 1", 10.0)
        mp.expect(r"Received \d+ parameters", 6.0)
        time.sleep(1.0)
        # MAVProxy's own "mode NAME" is broken for PX4 (it passes a tuple); its generic
        # COMMAND_LONG works: DO_SET_MODE 1, main 3 (POSCTL), then AUTO.LOITER.
        mp.run("long DO_SET_MODE 1 3 0", r"Mode POSCTL")
        mp.run("long DO_SET_MODE 1 4 3", r"Mode LOITER")
        mp.run("arm throttle", r"ARMED")
        # MAVProxy's take-off puts the height in param7: PX4 reads AMSL, so 20 never climbs.
        mp.run("takeoff 20", r"Already higher than takeoff altitude")
        mp.expect(r"NAV_TAKEOFF: ACCEPTED", 2.0)
        time.sleep(1.0)
        mp.run(f"takeoff {HOME_AMSL_M + 3.0:.1f}", r"NAV_TAKEOFF: ACCEPTED")
        mp.expect(r"Mode LOITER", 8.0, len(mp.lines) - 1)  # AUTO.TAKEOFF ends in HOLD
        mp.send("param set RTL_RETURN_ALT 4")
        time.sleep(0.5)
        mp.run("param show RTL_RETURN_ALT", r"RTL_RETURN_ALT\s+4")
        mp.run("long NAV_RETURN_TO_LAUNCH", r"Mode RTL")
        until_truth(truth, 2, 3.9)  # climbs to RTL_RETURN_ALT
        mp.run("long NAV_LAND", r"Mode LAND")
        mp.expect(r"DISARMED", 15.0)
        assert not any("fence breach" in ln for ln in mp.lines)
        assert time.monotonic() - t0 < 45.0
        assert stub.stop() == 0
    tr = read_truth_log(truth)[1]
    k = tr.mode.index("TAKEOFF")
    assert tr.enu[k : k + 40, 2].max() < 0.01  # 0.8 s in AUTO.TAKEOFF on the ground
    assert tr.enu[:, 2].max() == pytest.approx(4.0, abs=0.3)  # RTL_RETURN_ALT as set
    assert "RTL" in tr.mode and tr.mode[-1] == "LAND" and not tr.armed[-1]

