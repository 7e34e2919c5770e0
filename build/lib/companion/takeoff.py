"""Sans-IO auto-takeoff state machine (simulation and demos): GUIDED/arm/take off/fly.

Every step is confirmed by HEARTBEAT (mode, armed bit) and COMMAND_ACK and retried with a
capped backoff; a refused take-off or a self-disarm starts the sequence over. Time is passed
in; the machine returns the commands to send and never touches a socket.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from companion import mavlink as mc

log = logging.getLogger(__name__)

RETRY_FIRST_S = 0.5  # first resend of an unconfirmed step
RETRY_MAX_S = 4.0  # backoff cap
CLIMB_DONE_FRACTION = 0.9  # of takeoff_alt_m above home: take-off is done
CLIMB_TIMEOUT_S = 60.0  # no altitude after this long: take off again
PX4_OFFBOARD_PREP_S = 1.0  # PX4 wants a setpoint stream for ~1 s before OFFBOARD


class TakeoffState(enum.Enum):
    """Where a vehicle is in the auto-takeoff sequence."""

    WAIT = "wait"  # no heartbeat or position yet
    SET_MODE = "set_mode"  # ArduPilot: asking for GUIDED
    ARM = "arm"
    TAKEOFF = "takeoff"  # NAV_TAKEOFF sent, waiting for the ACK
    CLIMB = "climb"
    OFFBOARD = "offboard"  # PX4: streaming setpoints, then asking for OFFBOARD
    FLYING = "flying"  # done: the planner flies it
    HANDS_OFF = "hands_off"  # already flying in another mode, or landed: never touch


@dataclass(frozen=True)
class Command:
    """A COMMAND_LONG to send to one vehicle."""

    command: int
    params: tuple[float, ...] = ()


def takeoff_command(px4: bool, alt_m: float, rel_alt_m: float,
                    alt_amsl_m: float | None) -> Command:
    """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home, in each autopilot's own form.

    ArduCopter: param7 = metres above home, params 5-6 ignored. PX4: params 5-6 = target
    lat/lon (NaN: where it stands), param7 = altitude above mean sea level (NaN would be
    MIS_TAKEOFF_ALT, 2.5 m); ArduCopter's form would be a target at 0 deg, 0 deg, alt_m
    AMSL, which PX4 clamps to its current altitude and never climbs (mavlink-facts.md).
    Param4 (yaw) NaN: keep the current heading.
    """
    if not px4:
        return Command(mc.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_m))
    nan = math.nan
    target = nan if alt_amsl_m is None else alt_amsl_m - rel_alt_m + alt_m
    return Command(mc.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, nan, nan, nan, target))


class AutoTakeoff:
    """One vehicle's take-off sequence; ``step`` returns the commands due now."""

    def __init__(self, sysid: int, takeoff_alt_m: float,
                 on_state: Callable[[AutoTakeoff], None] | None = None) -> None:
        self.sysid = sysid
        self._on_state = on_state  # told after every state change (the owner's per-tick arrays)
        self.alt_m = takeoff_alt_m
        self.state = TakeoffState.WAIT
        self._next_s = 0.0
        self._backoff_s = RETRY_FIRST_S
        self._entered_s = 0.0
        self._acks: list[mc.CommandAck] = []
        self._restarts = 0
        self._hold_until_s = 0.0  # after a start-over, nothing is sent before this
        self.notes: list[str] = []  # human-readable transitions, drained by the owner

    @property
    def state(self) -> TakeoffState:
        """Where the sequence is."""
        return self._state

    @state.setter
    def state(self, state: TakeoffState) -> None:
        self._state = state
        # Plain attributes, read for every vehicle every tick.
        # in_progress: the sequence is running (the planner must not command the vehicle).
        self.in_progress = state not in (TakeoffState.FLYING, TakeoffState.HANDS_OFF)
        # wants_stream: PX4 needs zero-velocity setpoints streamed before OFFBOARD.
        self.wants_stream = state is TakeoffState.OFFBOARD
        if self._on_state is not None:
            self._on_state(self)

    def on_ack(self, ack: mc.CommandAck) -> None:
        """Remember an ACK for the next step (once the sequence is over, nothing reads them)."""
        if self.in_progress:
            self._acks.append(ack)

    def _go(self, state: TakeoffState, now: float, why: str) -> None:
        if state is not self.state:
            self.notes.append(f"takeoff {self.state.value} -> {state.value}: {why}")
            self.state = state
            self._entered_s = now
            self._next_s = now
            self._backoff_s = RETRY_FIRST_S

    def _due(self, now: float) -> bool:
        if now < self._next_s or now < self._hold_until_s:
            return False
        self._next_s = now + self._backoff_s
        self._backoff_s = min(self._backoff_s * 2.0, RETRY_MAX_S)
        return True

    def _restart(self, now: float, why: str) -> None:
        self._go(TakeoffState.SET_MODE, now, f"{why}; starting over")
        # The autopilot was not ready: wait longer after each start-over (capped).
        self._hold_until_s = now + min(RETRY_FIRST_S * 2.0**self._restarts, RETRY_MAX_S)
        self._restarts += 1

    def step(self, now: float, hb: mc.Heartbeat | None, rel_alt_m: float | None,
             alt_amsl_m: float | None = None) -> list[Command]:
        """Advance on the latest HEARTBEAT and altitude (above home, AMSL); return commands to send.

        ``alt_amsl_m`` (GLOBAL_POSITION_INT alt) gives PX4 its take-off target above mean sea
        level: home AMSL (alt - relative_alt) plus takeoff_alt_m.
        """
        acks, self._acks = self._acks, []
        s = self.state
        if s in (TakeoffState.FLYING, TakeoffState.HANDS_OFF):
            return []
        if hb is None or rel_alt_m is None:
            return []
        px4 = hb.autopilot == mc.MAV_AUTOPILOT_PX4
        if s is TakeoffState.WAIT:
            if hb.armed:
                if hb.accepts_setpoints:
                    self._go(TakeoffState.FLYING, now, f"already armed in {hb.mode_name}")
                else:
                    self._go(TakeoffState.HANDS_OFF, now, f"armed in {hb.mode_name}: pilot's")
                return []
            self._go(TakeoffState.ARM if px4 else TakeoffState.SET_MODE, now, "disarmed on ground")
            s = self.state
        refused = {a.command: a.result for a in acks if a.result != mc.MavResult.IN_PROGRESS}
        if s is TakeoffState.SET_MODE:
            if (px4 or hb.custom_mode == mc.COPTER_GUIDED) and now >= self._hold_until_s:
                self._go(TakeoffState.ARM, now, f"mode {hb.mode_name}")
                return self.step(now, hb, rel_alt_m, alt_amsl_m)
            if self._due(now):
                return [Command(mc.MAV_CMD_DO_SET_MODE,
                                (mc.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mc.COPTER_GUIDED))]
            return []
        if s is TakeoffState.ARM:
            if hb.armed:
                self._go(TakeoffState.TAKEOFF, now, "armed")
                return self.step(now, hb, rel_alt_m, alt_amsl_m)
            if not px4 and hb.custom_mode != mc.COPTER_GUIDED:
                self._go(TakeoffState.SET_MODE, now, f"mode changed to {hb.mode_name}")
                return []
            if self._due(now):
                return [Command(mc.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))]
            return []
        if s is TakeoffState.TAKEOFF:
            if not hb.armed:
                self._restart(now, "disarmed by the autopilot")
                return []
            result = refused.get(mc.MAV_CMD_NAV_TAKEOFF)
            if result == mc.MavResult.ACCEPTED or rel_alt_m > 0.25 * self.alt_m:
                self._go(TakeoffState.CLIMB, now, "take-off accepted")
                return []
            if result is not None:
                self._restart(now, f"take-off refused (result {result})")
                return []
            if self._due(now):
                return [takeoff_command(px4, self.alt_m, rel_alt_m, alt_amsl_m)]
            return []
        if s is TakeoffState.CLIMB:
            if not hb.armed:
                self._restart(now, "disarmed during the climb")
                return []
            if rel_alt_m >= CLIMB_DONE_FRACTION * self.alt_m:
                if px4:
                    self._go(TakeoffState.OFFBOARD, now, f"at {rel_alt_m:.1f} m")
                else:
                    self._go(TakeoffState.FLYING, now, f"at {rel_alt_m:.1f} m")
                return []
            if now - self._entered_s > CLIMB_TIMEOUT_S:
                self._go(TakeoffState.TAKEOFF, now, "climb timed out")
            return []
        if s is TakeoffState.OFFBOARD:
            if not hb.armed:
                self._restart(now, "disarmed before OFFBOARD")
                return []
            if hb.accepts_setpoints:
                self._go(TakeoffState.FLYING, now, "in OFFBOARD")
                return []
            if now - self._entered_s >= PX4_OFFBOARD_PREP_S and self._due(now):
                return [Command(mc.MAV_CMD_DO_SET_MODE,
                                (mc.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mc.PX4_MAIN_OFFBOARD, 0))]
            return []
        return []

    def rebooted(self, now: float) -> None:
        """The autopilot rebooted in flight: wait for it and take off again from the start."""
        self._restarts = 0
        self._backoff_s = RETRY_FIRST_S
        self._go(TakeoffState.WAIT, now, "autopilot rebooted")

    def landed(self, now: float) -> None:
        """The vehicle disarmed after flying: it stays on the ground (no second take-off)."""
        self._go(TakeoffState.HANDS_OFF, now, "disarmed after flight")
