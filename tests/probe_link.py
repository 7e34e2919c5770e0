"""The probes' view of a target autopilot: two recorded MAVLink links and how to boot it.

A ``Link`` is one pymavlink connection read by a thread that records every message from the
target's system (stamped with this machine's monotonic clock) and sends a companion
HEARTBEAT at 1 Hz. A ``Target`` is an autopilot reachable over two links (tests/probes.py
has the probes; the stub and the real autopilots subclass it). Link 1 is the companion's
link (ArduCopter SERIAL0; PX4's onboard link, udp 14540 + i); link 2 a second channel
(ArduCopter SERIAL1; PX4's GCS link, udp 18570 + i), where each target keeps
GLOBAL_POSITION_INT at ``WATCH_RATE_HZ`` to watch the vehicle.
pymavlink's ``mavutil`` is fine here: these are test tools, not the daemon.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

M = mavlink2
ARDUPILOT, PX4 = "ardupilot", "px4"

WATCH_RATE_HZ = 10.0  # GLOBAL_POSITION_INT on link 2, for the probes' own view
HEARTBEAT_PERIOD_S = 1.0
CONNECT_TIMEOUT_S = 60.0
ACK_TIMEOUT_S = 2.0
READY_TIMEOUT_S = 120.0  # a real ArduCopter needs 20-45 s (more on a loaded machine)


def _command_long(sysid: int, cmd: int, confirmation: int, p: list[float], mav: Any) -> None:
    mav.command_long_send(sysid, 1, cmd, confirmation, *p)


@dataclass
class Rec:
    """One message from the target's system, stamped with this machine's monotonic clock."""

    t: float
    msg: Any

    @property
    def kind(self) -> str:
        """pymavlink's message name."""
        return str(self.msg.get_type())


class Link:
    """One MAVLink connection to the target, read by a thread that records every message."""

    def __init__(self, url: str, sysid: int, source_system: int, name: str) -> None:
        self.url = url
        self.sysid = sysid
        self.source_system = source_system
        self.name = name
        self.recs: list[Rec] = []
        self.conn: Any = None
        self.streams_asked = False  # a probe changed this link's streams since boot
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.error = ""

    def open(self) -> Link:
        """Connect (retrying: ArduCopter's SERIAL1 opens after SERIAL0) and start reading."""
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while True:
            try:
                self.conn = mavutil.mavlink_connection(self.url, source_system=self.source_system,
                                                       source_component=M.MAV_COMP_ID_ONBOARD_COMPUTER)
                break
            except OSError as e:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{self.name}: cannot connect to {self.url}: {e}") from e
                time.sleep(0.5)
        # MAVLink 2 from the first byte: ArduPilot answers a MAVLink 1 sender in MAVLink 1
        # (no mission_type, no extensions).
        c = self.conn
        c.mav = mavlink2.MAVLink(c, srcSystem=self.source_system,
                                 srcComponent=M.MAV_COMP_ID_ONBOARD_COMPUTER)
        c.mav.robust_parsing = True
        c.WIRE_PROTOCOL_VERSION = "2.0"
        c.first_byte = False
        # Without autoreconnect pymavlink reports a closed TCP peer and carries on reading:
        # end this link instead.
        self.conn.handle_eof = self.conn.handle_disconnect = self._closed
        self._thread = threading.Thread(target=self._run, name=f"probe {self.name}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop reading and close the connection."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.conn is not None:
            self.conn.close()

    def _closed(self) -> None:
        raise ConnectionError(f"{self.name}: the autopilot closed the connection")

    def _run(self) -> None:
        next_hb = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    self.send(lambda mav: mav.heartbeat_send(
                        M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
                    next_hb = now + HEARTBEAT_PERIOD_S
                m = self.conn.recv_match(blocking=True, timeout=0.05)
                if m is None or m.get_type() == "BAD_DATA" or m.get_srcSystem() != self.sysid:
                    continue
                self.recs.append(Rec(time.monotonic(), m))
        except Exception as e:  # reported by the probe that reads this link
            self.error = f"{type(e).__name__}: {e}"

    # -- sending ---------------------------------------------------------------------------
    def send(self, fn: Callable[[Any], None]) -> None:
        """Call ``fn(mav)`` to send, one sender at a time."""
        with self._lock:
            fn(self.conn.mav)

    def command(self, cmd: int, *params: float, tries: int = 3) -> tuple[int | None, list[str]]:
        """COMMAND_LONG to the autopilot; (COMMAND_ACK result or None, STATUSTEXTs meanwhile)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        for attempt in range(tries):
            t0 = time.monotonic()
            self.send(functools.partial(_command_long, self.sysid, cmd, attempt, p))
            ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, ACK_TIMEOUT_S, since=t0)
            if ack is not None:
                time.sleep(0.2)  # the refusal's STATUSTEXT may follow the ack
                return int(ack.msg.result), self.texts(t0)
        return None, self.texts(time.monotonic() - tries * ACK_TIMEOUT_S)

    def set_interval(self, msg_id: int, hz: float) -> int | None:
        """SET_MESSAGE_INTERVAL on this link: hz > 0, 0 = off (-1 µs), None-like -> default."""
        self.streams_asked = True
        us = 1e6 / hz if hz > 0.0 else -1.0
        return self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, us)[0]

    def set_mode(self, autopilot: str, word: int) -> int | None:
        """DO_SET_MODE with a custom_mode word in the autopilot's encoding."""
        if autopilot == PX4:
            return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                (word >> 16) & 0xFF, (word >> 24) & 0xFF)[0]
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, word)[0]

    # -- reading -----------------------------------------------------------------------------
    def since(self, t0: float, kind: str | None = None, t1: float = math.inf) -> list[Rec]:
        """Records in [t0, t1) (of one message name)."""
        return [r for r in list(self.recs) if t0 <= r.t < t1 and (kind is None or r.kind == kind)]

    def texts(self, t0: float) -> list[str]:
        """STATUSTEXTs since ``t0``."""
        return [str(r.msg.text) for r in self.since(t0, "STATUSTEXT")]

    def wait(self, kind: str, pred: Callable[[Any], bool], timeout_s: float,
             since: float | None = None) -> Rec | None:
        """The first ``kind`` message after ``since`` (default now) with ``pred(msg)``, or None."""
        t0 = time.monotonic() if since is None else since
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            recs = self.recs
            n = len(recs)
            for r in recs[seen:n]:
                if r.t >= t0 and r.kind == kind and pred(r.msg):
                    return r
            seen = n
            if time.monotonic() > deadline:
                return None
            time.sleep(0.02)

    def heartbeat(self, timeout_s: float = 6.0) -> Any:
        """The next HEARTBEAT from the autopilot (component 1); AssertionError if none."""
        r = self.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout_s)
        assert r is not None, f"{self.name}: no HEARTBEAT in {timeout_s} s ({self.error})"
        return r.msg

    def rates(self, t0: float, t1: float) -> dict[int, float]:
        """Messages per second by message id from component 1 over [t0, t1)."""
        counts = Counter(r.msg.get_msgId() for r in self.since(t0, None, t1)
                         if r.msg.get_srcComponent() == 1)
        return {mid: n / (t1 - t0) for mid, n in sorted(counts.items())}


class Process(Protocol):
    """What a backend runs the autopilot in: it can be stopped."""

    def stop(self) -> object:
        """Stop it (and wait); what it returns is not used."""


@dataclass
class Target:
    """An autopilot under probe. Subclasses start and stop it; ``boot()`` gives fresh links."""

    name: str
    autopilot: str  # ARDUPILOT or PX4
    sysid: int
    compid: int = 1
    traffic: int = 0  # simulated ADS-B aircraft (0: none)
    measured: dict[str, dict[str, Any]] = field(default_factory=dict)
    link1: Link | None = None
    link2: Link | None = None
    boot_t: float = 0.0
    probes_since_boot: int = 0
    proc: Process | None = None  # the running autopilot, set by ``start``

    # -- what a backend provides --------------------------------------------------------------
    def start(self) -> tuple[Link, Link]:
        """Start the autopilot fresh (new working directory / process) and open both links."""
        raise NotImplementedError

    def stop(self) -> None:
        """Close the links and stop the autopilot."""
        for link in (self.link1, self.link2):
            if link is not None:
                link.close()
        self.link1 = self.link2 = None
        if self.proc is not None:
            self.proc.stop()
            self.proc = None

    def after_start(self) -> None:
        """Anything the backend does once the links are up (ArduCopter: SIM_ADSB_COUNT)."""

    # -- shared ------------------------------------------------------------------------------
    def boot(self) -> None:
        """(Re)start; back as soon as link 1 hears the autopilot (PX4 SIH can arm ~3 s after
        its start: a probe of the refusal must ask before then)."""
        if self.link1 is not None:
            self.stop()
        self.link1, self.link2 = self.start()
        self.boot_t = time.monotonic()
        self.probes_since_boot = 0
        self.l1.heartbeat(CONNECT_TIMEOUT_S)
        self.after_start()

    def watch(self) -> None:
        """GLOBAL_POSITION_INT on link 2 at WATCH_RATE_HZ (retried: a busy boot drops acks)."""
        self.l2.heartbeat(CONNECT_TIMEOUT_S)
        for _ in range(5):
            if self.l2.set_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, WATCH_RATE_HZ) == 0:
                return
            time.sleep(1.0)
        raise AssertionError(f"{self.name}: GLOBAL_POSITION_INT refused on link 2")

    @property
    def l1(self) -> Link:
        """Link 1 (the companion's)."""
        assert self.link1 is not None
        return self.link1

    @property
    def l2(self) -> Link:
        """Link 2 (another channel)."""
        assert self.link2 is not None
        return self.link2

    def begin(self, probe: str, *, fresh: bool = False, fresh_streams: bool = False) -> dict[str, Any]:
        """Start a probe (rebooting when it needs an untouched autopilot); its measurement dict."""
        if self.link1 is None or (fresh and self.probes_since_boot > 0) \
                or (fresh_streams and self.l1.streams_asked):
            self.boot()
        self.probes_since_boot += 1
        if not (fresh or fresh_streams):  # those look at the autopilot as it booted
            self.watch()
        out: dict[str, Any] = {}
        self.measured[probe] = out
        return out

    def position(self, timeout_s: float = READY_TIMEOUT_S) -> Any:
        """The latest GLOBAL_POSITION_INT on link 2 with a fix."""
        r = self.l2.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0 or m.lon != 0, timeout_s)
        assert r is not None, f"{self.name}: no position on link 2"
        return r.msg

    def mode(self) -> tuple[int, bool]:
        """(custom_mode, armed) from the next HEARTBEAT."""
        hb = self.l1.heartbeat()
        return int(hb.custom_mode), bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def wait_mode(self, word: int, timeout_s: float) -> bool:
        """True once a HEARTBEAT shows custom_mode ``word``."""
        r = self.l1.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == word,
                         timeout_s)
        return r is not None
