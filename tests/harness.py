"""The real-process harness of the integration tests: `sitl-stub` and `companion run` as processes.

Every end-to-end flight starts its processes here: ``Stack`` writes the configs under the test's
directory, starts the stub (ready once its log has a ``vehicle`` line per vehicle), starts or
runs the daemon (its stderr in a log file, never a pipe that can fill), reads the truth log and
always stops what it started. The ``stack`` fixture (tests/conftest.py) gives a test one Stack.
The module functions are the same steps for callers that keep their own processes
(benchmarks.faultrun and benchmarks.hostile, which the fault-matrix tests fly).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from companion.demo import stop_process
from sitl_stub.truth import TruthTrack, read_truth_log

READY_TIMEOUT_S = 60.0  # the stub announces every vehicle within this (a loaded machine is slow)
LOG_POLL_S = 0.1  # how often a log is read while waiting for a line
STOP_TIMEOUT_S = 10.0  # SIGTERM, then SIGKILL after this


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONUNBUFFERED="1")


def count_lines(log: Path, prefix: str) -> int:
    """Lines of ``log`` that start with ``prefix`` (0 while it does not exist)."""
    try:
        text = log.read_text(errors="replace")
    except FileNotFoundError:
        return 0
    return sum(ln.startswith(prefix) for ln in text.splitlines())


def wait_for_log(log: Path, text: str, count: int, timeout_s: float,
                 proc: subprocess.Popen[Any] | None = None) -> None:
    """Until ``text`` occurs ``count`` times in ``log``; AssertionError on timeout or exit."""
    deadline = time.monotonic() + timeout_s
    while True:
        body = log.read_text(errors="replace") if log.exists() else ""
        if body.count(text) >= count:
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"exited {proc.returncode} before {text!r}: {body[-3000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{text!r} not seen {count}x in {timeout_s:g} s: {body[-3000:]}")
        time.sleep(LOG_POLL_S)


def start_stub(cfg: Path | None, log: Path, n: int, *, truth: Path | None = None,
               extra: Sequence[str] = (), timeout_s: float = READY_TIMEOUT_S
               ) -> subprocess.Popen[bytes]:
    """Start `sitl-stub` (``--config cfg`` and ``extra``; stderr appended to ``log``) and return
    once it has announced ``n`` vehicles; AssertionError (process killed) if it does not."""
    args = [sys.executable, "-m", "sitl_stub"]
    if cfg is not None:
        args += ["--config", str(cfg)]
    if truth is not None:
        args += ["--truth-log", str(truth)]
    before = count_lines(log, "vehicle ")
    with log.open("ab") as f:
        p = subprocess.Popen([*args, *extra], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=f, env=_env())
    deadline = time.monotonic() + timeout_s
    while count_lines(log, "vehicle ") - before < n:
        if p.poll() is not None or time.monotonic() > deadline:
            stop_process(p)
            raise AssertionError(f"sitl-stub not ready (rc {p.returncode}): "
                                 f"{log.read_text(errors='replace')[-3000:]}")
        time.sleep(LOG_POLL_S)
    return p


def start_daemon(cfg: Path, log: Path, *, cwd: Path | None = None) -> subprocess.Popen[bytes]:
    """Start `companion run --config cfg` (stderr appended to ``log``; in ``cwd`` if given)."""
    with log.open("ab") as f:
        return subprocess.Popen([sys.executable, "-m", "companion", "run", "--config", str(cfg)],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=f,
                                env=_env(), cwd=cwd)


def stop_processes(*procs: subprocess.Popen[Any] | None) -> None:
    """SIGTERM each one still running, in the order given; SIGKILL what does not go."""
    for p in procs:
        if p is not None:
            stop_process(p, STOP_TIMEOUT_S)


def wait_exit(proc: subprocess.Popen[Any], timeout_s: float) -> int:
    """The exit status once ``proc`` ends; SIGTERM (its status kept) if it outlives ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(LOG_POLL_S)
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
    return int(proc.wait())


class Stack:
    """The processes of one flight; configs and logs under ``tmp``; all stopped on exit."""

    def __init__(self, tmp: Path, cfg_path: Path | None = None) -> None:
        self.tmp = tmp
        self.cfg_path = cfg_path
        self.truth_path = tmp / "truth.jsonl"
        self.stub_log = tmp / "stub.log"
        self.daemon_log = tmp / "daemon.log"
        self.stub: subprocess.Popen[bytes] | None = None
        self.daemons: list[subprocess.Popen[bytes]] = []

    @property
    def truth(self) -> Path:
        """The truth log's path."""
        return self.truth_path

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def write(self, name: str, text: str) -> Path:
        """Write a config (or any file) ``name`` under tmp; the first .toml is the flight's."""
        path = self.tmp / name
        path.write_text(text, encoding="utf-8")
        if self.cfg_path is None and name.endswith(".toml"):
            self.cfg_path = path
        return path

    def _cfg(self, cfg: Path | None) -> Path:
        path = cfg or self.cfg_path
        assert path is not None, "no config written"
        return path

    def start_stub(self, n_vehicles: int, *, cfg: Path | None = None, truth: bool = True,
                   extra: Sequence[str] = ()) -> subprocess.Popen[bytes]:
        """Start sitl-stub (truth log on unless told); return once it announced every vehicle."""
        self.stub = start_stub(self._cfg(cfg), self.stub_log, n_vehicles,
                               truth=self.truth_path if truth else None, extra=extra)
        return self.stub

    def start_daemon(self, *, cfg: Path | None = None, log: Path | None = None
                     ) -> subprocess.Popen[bytes]:
        """Start `companion run` on the flight's config; it runs until it exits or stop()."""
        d = start_daemon(self._cfg(cfg), log or self.daemon_log)
        self.daemons.append(d)
        return d

    def run_daemon(self, timeout_s: float, *, cfg: Path | None = None) -> None:
        """Run `companion run` until it exits (status 0 asserted); TimeoutExpired fails the test."""
        rc = self.start_daemon(cfg=cfg).wait(timeout_s)
        assert rc == 0, self.daemon_log.read_text()[-3000:]

    def wait_daemon_log(self, text: str, count: int, timeout_s: float) -> None:
        """Until the daemon's log has ``text`` ``count`` times (the daemon still running)."""
        wait_for_log(self.daemon_log, text, count, timeout_s,
                     self.daemons[-1] if self.daemons else None)

    def read_truth(self) -> dict[int, TruthTrack]:
        """The stub's truth log, per system id."""
        return read_truth_log(self.truth_path)

    def stop(self) -> None:
        """Stop the daemons, then the stub (each SIGTERM, then SIGKILL)."""
        stop_processes(*self.daemons, self.stub)

    def logs(self) -> dict[str, str]:
        """Both logs' text (for assertion messages)."""
        return {p.name: p.read_text(errors="replace") for p in (self.stub_log, self.daemon_log)
                if p.exists()}
