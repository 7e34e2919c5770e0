"""One real-autopilot flight: autopilot processes, the real ``companion run``, monitors, files.

Everything a flight writes stays in ``$COMPANION_SITL_OUT/<flight>/`` (default
``out/sitl``): each autopilot's working directory (its stdout, eeprom, dataflash or ulog),
the monitors' autopilot log (``autopilot.jsonl``), the daemon's config, its output and its
flight log. ``report.jsonl`` in the root gets one row per flight for
``scripts/test-sitl --report``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from tests.sitl.autopilots import ArduCopter, Autopilot, Px4, SitlBinaries
from tests.sitl.judge import Track
from tests.sitl.monitor import Monitor

ENV_SITL_OUT = "COMPANION_SITL_OUT"
ROOT = Path(__file__).resolve().parents[2]
DAEMON_STOP_TIMEOUT_S = 15.0
BIN = Path(sys.executable).parent


def out_root() -> Path:
    """Where flights write their files."""
    return Path(os.environ.get(ENV_SITL_OUT, str(ROOT / "out" / "sitl")))


class Flight:
    """``with Flight(name) as f``: autopilots added, then ``fly(config)``; all stopped on exit."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.bins = SitlBinaries.from_env()
        self.dir = out_root() / name
        if self.dir.exists():
            for p in sorted(self.dir.rglob("*"), reverse=True):
                if p.is_symlink() or p.is_file():
                    p.unlink()
                elif p.is_dir():
                    p.rmdir()
        self.dir.mkdir(parents=True, exist_ok=True)
        self.dir.chmod(0o700)  # it holds the control socket: owner only, as the daemon requires
        self.autopilots: list[Autopilot] = []
        self.monitors: dict[int, Monitor] = {}
        self.daemon: subprocess.Popen[bytes] | None = None
        self.daemon_rc: int | None = None
        self.t0 = time.time()

    # -- autopilots -------------------------------------------------------------------
    def arducopter(self, instance: int, home: tuple[float, float, float],
                   params: dict[str, float] | None = None, extra_args: tuple[str, ...] = ()) -> ArduCopter:
        """Start a real ArduCopter (instance, home); it waits for its SERIAL0 client."""
        ap = ArduCopter(self.bins, instance, self.dir / f"arducopter-{instance}", home=home,
                        params=params, extra_args=extra_args)
        ap.__enter__()
        self.autopilots.append(ap)
        return ap

    def px4(self, instance: int, home: tuple[float, float, float]) -> Px4:
        """Start a real PX4 SIH (instance, home)."""
        ap = Px4(self.bins, instance, self.dir / f"px4-{instance}", home=home)
        ap.__enter__()
        self.autopilots.append(ap)
        return ap

    def monitor(self, ap: Autopilot, adsb_rate_hz: float = 0.0,
                signing_key: bytes | None = None,
                prepare: Callable[[Any], object] | None = None) -> Monitor:
        """The judge's monitor on the autopilot's second link (started once)."""
        if ap.sysid not in self.monitors:
            url = (f"tcp:127.0.0.1:{ap.serial1}" if isinstance(ap, ArduCopter)
                   else f"udpout:127.0.0.1:{ap.gcs_port}")
            m = Monitor(url, ap.sysid, self.dir / "autopilot.jsonl", adsb_rate_hz=adsb_rate_hz,
                        signing_key=signing_key, prepare=prepare)
            m.__enter__()
            self.monitors[ap.sysid] = m
        return self.monitors[ap.sysid]

    # -- the daemon ----------------------------------------------------------------------
    @property
    def flight_log(self) -> Path:
        """The daemon's flight log."""
        return self.dir / "flight.jsonl"

    @property
    def control_socket(self) -> Path:
        """The daemon's control socket."""
        return self.dir / "control.sock"

    def start_daemon(self, config_text: str) -> None:
        """Write the config and start ``companion run`` on it."""
        cfg = self.dir / "companion.toml"
        cfg.write_text(config_text, encoding="utf-8")
        out = (self.dir / "daemon.log").open("wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.daemon = subprocess.Popen([str(BIN / "companion"), "run", "--config", str(cfg)],
                                       stdout=out, stderr=subprocess.STDOUT, cwd=self.dir, env=env)
        out.close()

    def wait_daemon(self, timeout_s: float) -> int:
        """Wait for the daemon to exit by itself (exit_when_arrived); AssertionError on timeout."""
        assert self.daemon is not None
        try:
            self.daemon_rc = self.daemon.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired as e:
            raise AssertionError(f"{self.name}: the daemon did not finish in {timeout_s:.0f} s; "
                                 f"see {self.dir}/daemon.log") from e
        return self.daemon_rc

    def wait_for(self, m: Monitor, pred: Callable[[Monitor], bool], timeout_s: float, what: str) -> None:
        """Block until ``pred(m)``; AssertionError naming ``what`` on timeout or if the daemon exits."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred(m):
                return
            if self.daemon is not None and self.daemon_rc is None and self.daemon.poll() is not None:
                raise AssertionError(f"{self.name}: the daemon exited (rc {self.daemon.returncode}) "
                                     f"before {what}: {self.daemon_output()[-1500:]}")
            time.sleep(0.2)
        raise AssertionError(f"{self.name}: sysid {m.sysid}: {what} not seen within {timeout_s} s")

    def stop_daemon(self) -> int:
        """SIGTERM the daemon (a user's systemctl stop) and wait for it."""
        if self.daemon is None:
            return 0
        if self.daemon.poll() is None:
            self.daemon.send_signal(signal.SIGTERM)
            try:
                self.daemon.wait(timeout=DAEMON_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.daemon.kill()
                self.daemon.wait()
        self.daemon_rc = self.daemon.returncode
        return self.daemon_rc

    def daemon_output(self) -> str:
        """What the daemon printed."""
        p = self.dir / "daemon.log"
        return p.read_text(errors="replace") if p.exists() else ""

    def records(self, kind: str | None = None) -> list[dict[str, Any]]:
        """The daemon's flight-log records (of one ``type``)."""
        if not self.flight_log.exists():
            return []
        out = []
        for line in self.flight_log.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a stop
            if kind is None or rec.get("type") == kind:
                out.append(rec)
        return out

    def events(self, event: str) -> list[dict[str, Any]]:
        """The flight log's ``event`` records of one kind."""
        return [r for r in self.records("event") if r.get("event") == event]

    # -- judging -------------------------------------------------------------------------
    def tracks(self, origin: tuple[float, float, float]) -> list[Track]:
        """Every vehicle's own track (the monitors' samples) in ENU from ``origin``."""
        out = []
        for sysid, m in sorted(self.monitors.items()):
            with m.lock:
                samples = list(m.samples)
            out.append(Track.from_samples(sysid, samples, origin))
        return out

    def report(self, row: dict[str, Any]) -> None:
        """One row of the real-autopilot table (scripts/test-sitl --report)."""
        row = {"flight": self.name, "time_s": round(time.time() - self.t0, 1), **row}
        with (out_root() / "report.jsonl").open("a", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")

    def __enter__(self) -> Flight:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop_daemon()
        for m in self.monitors.values():
            m.__exit__(None, None, None)
        for ap in self.autopilots:
            ap.stop()


def vehicle_block(sysid: int, link: str, goal: Sequence[float] | None = None, **extra: str) -> str:
    """A ``[[vehicle]]`` table: goal as ENU (east, north, up) metres; extra keys verbatim."""
    lines = ["[[vehicle]]", f"system_id = {sysid}", f'link = "{link}"']
    if goal is not None:
        lines.append(f"goal = {{ east_m = {goal[0]}, north_m = {goal[1]}, up_m = {goal[2]} }}")
    lines += [f"{k} = {v}" for k, v in extra.items()]
    return "\n".join(lines) + "\n"
