"""The judge's own view of a flight: the autopilot's GLOBAL_POSITION_INT on its second link.

A ``Monitor`` connects to an autopilot's second link (ArduCopter SERIAL1, PX4's GCS link),
asks for GLOBAL_POSITION_INT at ``MONITOR_RATE_HZ`` on that link (rates are per channel, so
the daemon's link is untouched), and records every position, heartbeat and STATUSTEXT in a
JSON Lines autopilot log. The flight is judged on these samples, never on the daemon's view.
pymavlink's ``mavutil`` is fine here: the monitor is a test tool, not the daemon.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from pymavlink import mavutil

MONITOR_RATE_HZ = 10.0
CONNECT_TIMEOUT_S = 60.0
HEARTBEAT_PERIOD_S = 1.0
INTERVAL_RETRY_S = 2.0
MSG_GLOBAL_POSITION_INT = 33
MSG_ADSB_VEHICLE = 246


@dataclass
class Sample:
    """One GLOBAL_POSITION_INT as the autopilot sent it, stamped with the monitor's clock."""

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    rel_alt_m: float
    vel_ned: tuple[float, float, float]


@dataclass(frozen=True)
class Report:
    """One ADSB_VEHICLE as the autopilot sent it on the monitor's link."""

    t: float
    icao: int
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass
class Monitor:
    """``with Monitor(url, sysid, log_path)``: record one autopilot's own position stream."""

    url: str
    sysid: int
    log_path: Path
    source_system: int = 250
    adsb_rate_hz: float = 0.0  # also ask for ADSB_VEHICLE on this link (0: not)
    signing_key: bytes | None = None  # sign what the monitor sends (a signed autopilot)
    # Run on the monitor's connection before it starts recording (e.g. a mission upload):
    # PX4's GCS link answers only the first address it heard from, so the same socket must.
    prepare: Callable[[Any], object] | None = None
    samples: list[Sample] = field(default_factory=list)
    traffic: list[Report] = field(default_factory=list)
    modes: list[tuple[float, int, bool]] = field(default_factory=list)  # (t, custom_mode, armed)
    texts: list[tuple[float, str]] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _conn: Any = None
    _log: IO[str] | None = None
    error: str = ""
    signed: int = 0  # frames from the autopilot that carried a signature
    unsigned: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __enter__(self) -> Monitor:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = self.log_path.open("a", encoding="utf-8")
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while True:
            try:
                self._conn = mavutil.mavlink_connection(self.url, source_system=self.source_system,
                                                        source_component=190, autoreconnect=True)
                if self.signing_key is not None:
                    self._conn.setup_signing(self.signing_key, sign_outgoing=True)
                break
            except OSError as e:  # SERIAL1 opens only once SERIAL0 has a client
                if time.monotonic() > deadline:
                    raise RuntimeError(f"monitor: cannot connect to {self.url}: {e}") from e
                time.sleep(0.5)
        if self.prepare is not None:
            from tests.sitl.upload import wait_heartbeat

            wait_heartbeat(self._conn, self.url)
            self.prepare(self._conn)
        self._thread = threading.Thread(target=self._run, name=f"monitor {self.sysid}", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._conn is not None:
            self._conn.close()
        if self._log is not None:
            self._log.close()

    def _write(self, rec: dict[str, Any]) -> None:
        assert self._log is not None
        self._log.write(json.dumps(rec) + "\n")

    def _run(self) -> None:
        conn = self._conn
        next_hb = 0.0
        next_interval = 0.0
        asks = [(MSG_GLOBAL_POSITION_INT, MONITOR_RATE_HZ)]
        if self.adsb_rate_hz > 0.0:
            asks.append((MSG_ADSB_VEHICLE, self.adsb_rate_hz))
        accepted = 0  # COMMAND_ACKs carry no message id: every rate is asked until all are in
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                            mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                    next_hb = now + HEARTBEAT_PERIOD_S
                if accepted < len(asks) and now >= next_interval:
                    accepted = 0
                    for mid, hz in asks:
                        conn.mav.command_long_send(self.sysid, 1, 511, 0, mid, 1e6 / hz,
                                                   0, 0, 0, 0, 0)
                    next_interval = now + INTERVAL_RETRY_S
                m = conn.recv_match(blocking=True, timeout=0.1)
                if m is None:
                    continue
                if m.get_srcSystem() != self.sysid:
                    continue
                if getattr(m, "_signed", False):
                    self.signed += 1
                else:
                    self.unsigned += 1
                kind = m.get_type()
                t = time.time()
                if kind == "GLOBAL_POSITION_INT":
                    s = Sample(t, m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0, m.relative_alt / 1000.0,
                               (m.vx / 100.0, m.vy / 100.0, m.vz / 100.0))
                    if s.lat_deg == 0.0 and s.lon_deg == 0.0:
                        continue  # no fix yet
                    with self.lock:
                        self.samples.append(s)
                    self._write({"t": t, "type": "position", "sysid": self.sysid, "lat_deg": s.lat_deg,
                                 "lon_deg": s.lon_deg, "alt_m": s.alt_m, "rel_alt_m": s.rel_alt_m,
                                 "vel_ned": list(s.vel_ned)})
                elif kind == "COMMAND_ACK" and m.command == 511 and m.result == 0:
                    accepted += 1
                elif kind == "ADSB_VEHICLE":
                    r = Report(t, int(m.ICAO_address), m.lat / 1e7, m.lon / 1e7, m.altitude / 1000.0)
                    with self.lock:
                        self.traffic.append(r)
                    self._write({"t": t, "type": "adsb", "sysid": self.sysid, "icao": r.icao,
                                 "lat_deg": r.lat_deg, "lon_deg": r.lon_deg, "alt_m": r.alt_m})
                elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                    armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    if not self.modes or self.modes[-1][1:] != (m.custom_mode, armed):
                        with self.lock:
                            self.modes.append((t, m.custom_mode, armed))
                        self._write({"t": t, "type": "mode", "sysid": self.sysid,
                                     "custom_mode": m.custom_mode, "armed": armed})
                elif kind == "STATUSTEXT":
                    text = str(m.text)
                    with self.lock:
                        self.texts.append((t, text))
                    self._write({"t": t, "type": "statustext", "sysid": self.sysid, "text": text})
        except Exception as e:  # reported by the test that reads the monitor (error)
            self.error = f"{type(e).__name__}: {e}"

    def last(self) -> Sample | None:
        """The latest position, or None."""
        with self.lock:
            return self.samples[-1] if self.samples else None

    def wait_for(self, pred: Any, timeout_s: float, what: str) -> None:
        """Block until ``pred(self)`` is true; AssertionError naming ``what`` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred(self):
                return
            time.sleep(0.2)
        raise AssertionError(f"sysid {self.sysid}: {what} not seen within {timeout_s} s")
