"""One configured vehicle: its latest telemetry, its explicit link state (every transition in
``Vehicle.transition``), its stream-rate requests and its take-off."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from companion import mavlink as mc
from companion.config import Config, VehicleConfig
from companion.replay import BootTimeline, HeartbeatConfirm
from companion.takeoff import AutoTakeoff, Command, TakeoffState

MSG_INTERVAL_RETRY_S = 1.0  # SET_MESSAGE_INTERVAL resent until a COMMAND_ACK
# What PX4's onboard link streams by default and the daemon never reads (mavlink-facts.md,
# "Stream load": ~300 of its ~400 frames/s): switched off on that link (-1), one
# SET_MESSAGE_INTERVAL each, after GLOBAL_POSITION_INT is set to the tick rate. Rates are per
# link, so a ground station's stream is untouched. ATTITUDE, ATTITUDE_QUATERNION,
# LOCAL_POSITION_NED, HIGHRES_IMU, ODOMETRY.
PX4_QUIET_IDS = (30, 31, 32, 105, 331)
MSG_INTERVAL_DISABLE = -1.0
# A refused rate of these leaves the daemon without what it needs from that vehicle.
STREAM_NEEDS = {mc.MSG_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT", mc.MSG_ADSB_VEHICLE: "ADSB_VEHICLE"}
STREAM_LOSS = {mc.MSG_GLOBAL_POSITION_INT: "positions arrive at the autopilot's own rate",
               mc.MSG_ADSB_VEHICLE: "no manned traffic will be heard from this vehicle"}
MISSION_CURRENT_INTERVAL_US = 1e6  # MISSION_CURRENT (its total) at 1 Hz: a changed plan is seen


@dataclass(frozen=True)
class Streams:
    """What the daemon asks of every autopilot on its link (message rates, per channel)."""

    tick_rate_hz: float
    quiet: bool = True  # PX4: the onboard link's unread streams off
    adsb_rate_hz: float = 0.0  # ADSB_VEHICLE; 0: not asked (traffic avoidance off)

    @classmethod
    def of(cls, cfg: Config) -> Streams:
        """The streams a config needs."""
        return cls(cfg.planner.tick_rate_hz, cfg.daemon.quiet_streams,
                   cfg.adsb.stream_rate_hz if cfg.adsb.enabled else 0.0)


class LinkState(enum.Enum):
    """Health of one vehicle's data, from HEARTBEAT and GLOBAL_POSITION_INT age."""

    CONNECTING = "connecting"  # no heartbeat and position yet
    HEALTHY = "healthy"
    STALE = "stale"  # position older than position_stale_s, or heartbeat timed out
    LOST = "lost"  # position older than position_lost_s


@dataclass(frozen=True)
class Note:
    """Something worth one log line and one flight-log event (``vid``: the vehicle's id)."""

    vid: int | None
    event: str
    detail: str


@dataclass(frozen=True)
class Outgoing:
    """A command for one vehicle: the link layer encodes it on that vehicle's link."""

    vid: int
    sysid: int
    compid: int
    command: Command


@dataclass
class Vehicle:
    """One configured vehicle: its latest telemetry and its explicit link state."""

    cfg: VehicleConfig
    slot: int
    vid: int  # unique in the fleet (Config.vehicle_ids): the planner's id and every log's key
    link: str  # the link, normalised (config.link_key)
    state: LinkState = LinkState.CONNECTING
    hb: mc.Heartbeat | None = None
    pos: mc.GlobalPosition | None = None
    hb_t: float = -math.inf
    pos_t: float = -math.inf
    fixes: int = 0  # positions received (a new one since the last tick adds travel)
    interval_acked: bool = False  # every SET_MESSAGE_INTERVAL of interval_plan answered
    interval_step: int = 0  # the next one of interval_plan to send
    interval_next_s: float = 0.0
    takeoff: AutoTakeoff | None = None
    arrived: bool = False
    arrival_acked: bool = False
    arrival_next_s: float = 0.0
    was_flying: bool = False
    on_arrival: str = ""  # "": the config's; a route's last point may say "land" or "rtl"
    mode: str = ""
    armed: bool = False
    notes: list[Note] = field(default_factory=list)
    boot: BootTimeline = field(default_factory=BootTimeline)  # replays: companion.replay
    hb_confirm: HeartbeatConfirm = field(default_factory=HeartbeatConfirm)

    @property
    def sysid(self) -> int:
        """MAVLink system id."""
        return self.cfg.system_id

    @property
    def key(self) -> str:
        """Stable name of this vehicle across restarts: ``SYSID@LINK`` (state directory)."""
        return f"{self.sysid}@{self.link}"

    @property
    def compid(self) -> int:
        """The autopilot's component id (the target of our commands)."""
        return self.cfg.component_id

    def transition(self, new: LinkState, now: float, why: str) -> None:
        """The only place the link state changes; each change is noted once."""
        if new is self.state:
            return
        old, self.state = self.state, new
        self.notes.append(Note(self.vid, "link", f"{old.value} -> {new.value} ({why})"))
        if new is LinkState.HEALTHY and old is LinkState.LOST:
            self.restart_intervals(now)  # the autopilot may have rebooted: ask again

    def restart_intervals(self, now: float) -> None:
        """Ask for the stream rates again from the first (the autopilot's are back to defaults)."""
        self.interval_acked = False
        self.interval_step = 0
        self.interval_next_s = now

    def interval_plan(self, streams: Streams) -> list[tuple[float, float]]:
        """(message id, interval us) to set on this link: positions at the tick rate, PX4 quiet."""
        plan = [(float(mc.MSG_GLOBAL_POSITION_INT), float(round(1e6 / streams.tick_rate_hz)))]
        if streams.quiet and self.hb is not None and self.hb.autopilot == mc.MAV_AUTOPILOT_PX4:
            plan += [(float(m), MSG_INTERVAL_DISABLE) for m in PX4_QUIET_IDS]
        if self.cfg.mission == "autopilot":
            plan.append((float(mc.MSG_MISSION_CURRENT), MISSION_CURRENT_INTERVAL_US))
        if streams.adsb_rate_hz > 0.0:
            plan.append((float(mc.MSG_ADSB_VEHICLE), float(round(1e6 / streams.adsb_rate_hz))))
        return plan

    def on_interval_ack(self, result: int, streams: Streams) -> None:
        """A SET_MESSAGE_INTERVAL answered (refused too: then that rate stays as it is)."""
        plan = self.interval_plan(streams)
        mid = int(plan[min(self.interval_step, len(plan) - 1)][0])
        self.notes.append(Note(self.vid, "interval", f"message {mid}: result {result}"))
        if result != mc.MavResult.ACCEPTED and mid in STREAM_NEEDS:
            self.notes.append(Note(self.vid, "interval", f"{STREAM_NEEDS[mid]} refused the rate "
                                   f"asked (result {result}): {STREAM_LOSS[mid]}"))
        self.interval_step += 1
        self.interval_next_s = 0.0
        self.interval_acked = self.interval_step >= len(plan)

    def on_heartbeat(self, hb: mc.Heartbeat, now: float) -> None:
        """A HEARTBEAT from this vehicle's autopilot."""
        self.hb, self.hb_t = hb, now
        if hb.mode_name != self.mode or hb.armed != self.armed:
            armed = "armed" if hb.armed else "disarmed"
            self.notes.append(Note(self.vid, "mode", f"{hb.mode_name} {armed}"))
            if self.armed and not hb.armed and self.was_flying and self.takeoff is not None:
                self.takeoff.landed(now)
            self.mode, self.armed = hb.mode_name, hb.armed

    def on_reboot(self, now: float) -> None:
        """The autopilot rebooted: with auto-takeoff, a vehicle short of its goal starts over."""
        self.notes.append(Note(self.vid, "reboot", "autopilot boot time went back to "
                               f"{self.boot.last_ms} ms, with a new heartbeat stream"))
        self.restart_intervals(now)  # its stream rates are back to defaults
        self.was_flying = False
        if self.takeoff is not None and not self.arrived:
            self.takeoff.rebooted(now)

    def controllable(self) -> bool:
        """Pilot authority first: healthy, armed, GUIDED/OFFBOARD, not mid take-off."""
        if self.state is not LinkState.HEALTHY or self.hb is None:
            return False
        if self.takeoff is not None and self.takeoff.in_progress:
            return False
        return self.hb.accepts_setpoints

    def poll(self, now: float, streams: Streams) -> list[Command]:
        """Commands this vehicle needs now (message interval, take-off steps)."""
        out: list[Command] = []
        if self.hb is None:
            return out
        hb_fresh = now - self.hb_t < MSG_INTERVAL_RETRY_S * 2
        if not self.interval_acked and now >= self.interval_next_s and hb_fresh:
            self.interval_next_s = now + MSG_INTERVAL_RETRY_S
            plan = self.interval_plan(streams)
            out.append(Command(mc.MAV_CMD_SET_MESSAGE_INTERVAL,
                               plan[min(self.interval_step, len(plan) - 1)]))
        if self.takeoff is not None and self.state is LinkState.HEALTHY:
            rel = self.pos.rel_alt_m if self.pos is not None else None
            amsl = self.pos.alt_m if self.pos is not None else None
            out += self.takeoff.step(now, self.hb, rel, amsl)
            for n in self.takeoff.notes:
                self.notes.append(Note(self.vid, "takeoff", n))
            self.takeoff.notes.clear()
            if self.takeoff.state is TakeoffState.FLYING:
                self.was_flying = True
        return out
