"""Whole-stack flights for the integration tests: `sitl-stub` and `companion run` as real processes.

``Stack`` starts the processes (the stub first, ready once it has printed a ``vehicle`` line per
vehicle), writes their logs under the test's directory and always stops them; ``fly_scenario``
flies a scenario file from the ground on free loopback ports and judges the stub's truth log.
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from companion.config import Config, load_config
from companion.demo import free_udp_ports, stack_config, stop_process, tracks_from_truth
from companion.report import compute_report
from companion.scenario import scenario_of
from sitl_stub.truth import read_truth_log

BIN = Path(sys.executable).parent  # the console scripts of this environment
READY_TIMEOUT_S = 15.0  # the stub announces every vehicle within this
EXIT_GRACE_S = 30.0  # a flight's daemon exits (exit_when_arrived) within its duration + this


class Stack:
    """The processes of one flight on ``cfg_path``; logs in ``tmp``; stopped on exit."""

    def __init__(self, cfg_path: Path, tmp: Path) -> None:
        self.cfg_path = cfg_path
        self.tmp = tmp
        self.truth = tmp / "truth.jsonl"
        self.stub_log = tmp / "stub.log"
        self.daemon_log = tmp / "daemon.log"
        self._procs: list[subprocess.Popen[bytes]] = []
        self._files: list[IO[bytes]] = []

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        for p in reversed(self._procs):
            stop_process(p)
        for f in self._files:
            f.close()

    def _log(self, path: Path) -> IO[bytes]:
        f = path.open("wb")
        self._files.append(f)
        return f

    def start_stub(self, n_vehicles: int) -> None:
        """Start sitl-stub with a truth log; return once it has announced every vehicle."""
        stub = subprocess.Popen([str(BIN / "sitl-stub"), "--config", str(self.cfg_path),
                                 "--truth-log", str(self.truth)], stderr=self._log(self.stub_log))
        self._procs.append(stub)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline:
            text = self.stub_log.read_text()
            if sum(ln.startswith("vehicle ") for ln in text.splitlines()) >= n_vehicles:
                return
            assert stub.poll() is None, f"sitl-stub exited {stub.returncode}: {text}"
            time.sleep(0.1)
        raise AssertionError(f"sitl-stub not ready: {self.stub_log.read_text()}")

    def run_daemon(self, timeout_s: float) -> None:
        """Run `companion run` until it exits (status 0 asserted); TimeoutExpired fails the test."""
        daemon = subprocess.Popen([str(BIN / "companion"), "run", "--config", str(self.cfg_path)],
                                  stderr=self._log(self.daemon_log))
        self._procs.append(daemon)
        rc = daemon.wait(timeout_s)
        assert rc == 0, self.daemon_log.read_text()[-3000:]


@dataclass(frozen=True)
class Flown:
    """A finished flight: its config, the report on the truth log, and where the logs are."""

    cfg: Config
    report: dict[str, Any]
    flight_log: Path
    stub_log: str


def fly_scenario(src: Path, tmp: Path) -> Flown:
    """Fly scenario file ``src`` from the ground on the stack; judge the truth log (shapes too)."""
    cfg = load_config(src)
    run_cfg = tmp / src.name
    run_cfg.write_text(stack_config(src.read_text(), free_udp_ports(len(cfg.vehicles)),
                                    tmp / "flight.jsonl"))
    with Stack(run_cfg, tmp) as stack:
        stack.start_stub(len(cfg.vehicles))
        stack.run_daemon(cfg.sim.duration_s + EXIT_GRACE_S)
    sc = scenario_of(cfg)
    rep = compute_report(tracks_from_truth(read_truth_log(stack.truth), sc), cfg.planner,
                         sc.obstacles, shapes=sc.shapes)
    return Flown(cfg, rep, tmp / "flight.jsonl", stack.stub_log.read_text())
