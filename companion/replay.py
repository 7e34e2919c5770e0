"""Replay defences for unsigned links, per vehicle: which boot a position belongs to, and
whether a HEARTBEAT's change of mode or armed state is confirmed. Sans-IO, time passed in.

A frame's content decides, not its MAVLink sequence number: with old frames replayed at
several times the real rate, a window of accepted sequence numbers is pushed ahead of the
real stream by the replays that fall in it (1 in 16), and the real frames are then refused;
time_boot_ms and the heartbeat's own rhythm cannot be pushed that way. What is decided here:

- **Positions.** ``time_boot_ms`` only goes up within one boot. A position stamped at or before
  the last one taken is old (reordered, duplicated, replayed) and is refused, unless it starts a
  new boot: its boot instant (arrival time minus ``time_boot_ms``) is no earlier than the last
  position of the old boot, it is followed by REBOOT_CONFIRM_FIXES positions of the same boot
  in order over at least REBOOT_CONFIRM_S, with no position of the old boot in between, and a
  HEARTBEAT arrives meanwhile. A
  recorded frame from the middle of a flight, replayed later, has a boot instant long before
  the vehicle's last position: it can never pass for a reboot.
- **Heartbeats.** A HEARTBEAT that changes the mode or the armed state is believed once
  another agrees at least HB_CONFIRM_S later with none in between saying otherwise, and the
  vehicle's own clock says that much time went by meanwhile: positions taken since the change
  was first seen span HB_CONFIRM_S of ``time_boot_ms``. The autopilot sends one heartbeat a
  second, so a change nobody asked for (a pilot's, a failsafe's) is taken two seconds late
  (setpoints outside GUIDED/OFFBOARD are ignored by the autopilot meanwhile); replayed old
  heartbeats are contradicted by a real one before they are, even when the vehicle's stream
  stalls for seconds (a loaded link or computer): a stalled stream advances no vehicle clock.
  With the vehicle's clock stopped (no position taken: none yet, or the stream gone after
  the change, as when a GNSS loss sends it to LAND) the change is believed after
  HB_CONFIRM_SILENT_S of agreement. A change the daemon asked for and the autopilot
  acknowledged is taken at once. Replays of the state before a change can delay its
  confirmation for as long as they keep coming.

What only signing protects against: forged frames (any content, made up by whoever can send
to the link), and a replay of a whole recorded stream in order and in real time.
"""

from __future__ import annotations

from dataclasses import dataclass

REBOOT_CONFIRM_FIXES = 5  # positions of a new boot, in order, before it is believed ...
REBOOT_CONFIRM_S = 0.35  # ... arriving over at least this long (5 fixes at 10 Hz: 0.4 s), not a burst
BOOT_SLOP_S = 2.0  # latency and clock drift allowed between boot-instant estimates
# A changed state must be seen again at least this much later, with none in between saying
# otherwise: 1.5 heartbeat periods (autopilots send HEARTBEAT at 1 Hz), so that any two
# replays this far apart have a real heartbeat between them.
HB_CONFIRM_S = 1.5
HB_CONFIRM_MS = int(HB_CONFIRM_S * 1000)  # the same span on the vehicle's clock
# With no position stream to tell the vehicle's time by, a change that nothing contradicts for
# this long is believed: a real heartbeat would have come in between unless the link is gone.
HB_CONFIRM_SILENT_S = 10.0
# A change the daemon asked for and the autopilot accepted (COMMAND_ACK) is taken with the
# first heartbeat that shows it, within this long of the ACK: a take-off cannot wait out
# ArduCopter's disarm-on-the-ground timer while replays of the old state keep coming.
EXPECT_S = 3.0


@dataclass
class _Candidate:
    boot_at_s: float  # arrival time minus time_boot_ms, on our clock
    last_ms: int
    fixes: int
    since_s: float


class BootTimeline:
    """One vehicle's boot, from its positions' ``time_boot_ms``; ``judge`` says what a fix is."""

    def __init__(self) -> None:
        self.last_ms: int | None = None  # time_boot_ms of the last position taken
        self.last_at_s = -float("inf")  # when it arrived
        self._cand: _Candidate | None = None

    def judge(self, time_boot_ms: int, now: float, hb_at_s: float) -> str:
        """'take' (same boot, newer), 'reboot' (a confirmed new boot: take it), 'old' (refuse)
        or 'candidate' (refuse: a fix of what may be a new boot, not yet confirmed).

        ``hb_at_s``: arrival time of the vehicle's latest HEARTBEAT (a new boot heartbeats).
        """
        last = self.last_ms
        if last is None or time_boot_ms > last:
            self._cand = None  # the boot we follow goes on: whatever seemed to start was not one
            self._took(time_boot_ms, now)
            return "take"
        boot_at = now - time_boot_ms * 1e-3
        if boot_at < self.last_at_s - BOOT_SLOP_S:
            return "old"  # booted before the last position we took came in: a replay
        c = self._cand
        if c is None or abs(boot_at - c.boot_at_s) > BOOT_SLOP_S or time_boot_ms <= c.last_ms:
            self._cand = _Candidate(boot_at, time_boot_ms, 1, now)
            return "candidate"
        c.fixes += 1
        c.last_ms = time_boot_ms
        if c.fixes >= REBOOT_CONFIRM_FIXES and hb_at_s > c.since_s \
                and now - c.since_s >= REBOOT_CONFIRM_S:
            self._cand = None
            self._took(time_boot_ms, now)
            return "reboot"
        return "candidate"

    def _took(self, time_boot_ms: int, now: float) -> None:
        self.last_ms = time_boot_ms
        self.last_at_s = now


@dataclass
class _Pending:
    state: tuple[int, bool]
    since_s: float  # when it was first seen, on our clock
    first_ms: int | None = None  # time_boot_ms of the first position taken since
    last_ms: int | None = None  # ... and of the latest


class HeartbeatConfirm:
    """One vehicle's believed (mode, armed): a change counts once confirmed; ``see`` says so."""

    def __init__(self) -> None:
        self.state: tuple[int, bool] | None = None  # (custom_mode, armed) believed
        self._pending: _Pending | None = None
        self._expect: tuple[bool | None, bool, float] | None = None  # armed, mode, until

    def expect(self, now: float, *, armed: bool | None = None, mode: bool = False) -> None:
        """An accepted command will change the armed state (to ``armed``) or the mode."""
        self._expect = (armed, mode, now + EXPECT_S)

    def position(self, time_boot_ms: int) -> None:
        """A position that is not old (BootTimeline: taken, or a new boot's): its clock went on.

        A new boot's fixes count before the boot is confirmed, since that takes a believed
        heartbeat: its changed state (disarmed) must not wait for the boot.
        """
        p = self._pending
        if p is None:
            return
        if p.first_ms is None or time_boot_ms < p.first_ms:  # the first, or a new boot's
            p.first_ms = time_boot_ms
        p.last_ms = time_boot_ms

    def see(self, custom_mode: int, armed: bool, now: float) -> bool:
        """True if a HEARTBEAT with this state is to be believed now (False: wait, or a replay)."""
        st = (custom_mode, armed)
        if self.state is None or st == self.state:
            self.state = st
            self._pending = None
            return True
        e = self._expect
        if e is not None and now <= e[2]:
            mode_ok = custom_mode == self.state[0] or e[1]
            armed_ok = armed == self.state[1] or e[0] == armed
            if mode_ok and armed_ok:
                self.state = st
                self._pending = self._expect = None
                return True
        p = self._pending
        if p is None or p.state != st:
            self._pending = _Pending(st, now)
            return False
        waited = now - p.since_s
        # The vehicle's clock must go on too, unless it stopped (positions gone) long since.
        span_ms = 0 if p.first_ms is None or p.last_ms is None else p.last_ms - p.first_ms
        if waited < HB_CONFIRM_SILENT_S and (waited < HB_CONFIRM_S or span_ms < HB_CONFIRM_MS):
            return False
        self.state = st
        self._pending = None
        return True
