"""One simulated autopilot, sans-IO: MAVLink bytes in, MAVLink bytes out, time passed in.

A ``Vehicle`` owns the protocol and behaviour of one system id (component 1): readiness,
arming, flight modes, guidance, command handling, telemetry streams per peer, signing and
faults. Its body lives in a shared ``World`` (vectorised physics) at ``index``; the vehicle
only writes guidance targets there and reads the true state back.

Peers are opaque hashable keys chosen by the I/O layer (one per link or TCP connection);
each has its own pymavlink parser/encoder (sequence numbers, partial frames, signing link id)
and its own stream rates, as MAVLink's per-channel SET_MESSAGE_INTERVAL requires.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Hashable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from companion.config import FaultConfig, StubConfig
from sitl_stub.faults import DelayLine, GpsFaults, enu_offset_to_degrees, fault_rng
from sitl_stub.world import World

PeerKey = Hashable
M = mavlink

# COMMAND_ACK results, typed (pymavlink's constants are untyped).
RESULT_ACCEPTED: int = M.MAV_RESULT_ACCEPTED
RESULT_DENIED: int = M.MAV_RESULT_DENIED
RESULT_FAILED: int = M.MAV_RESULT_FAILED
RESULT_UNSUPPORTED: int = M.MAV_RESULT_UNSUPPORTED

# --- rates and timings (everything else comes from StubConfig / FaultConfig) ------------------
HEARTBEAT_INTERVAL_S = 1.0
SYS_STATUS_INTERVAL_S = 1.0
EXTENDED_SYS_STATE_INTERVAL_S = 1.0
GPS_RAW_INTERVAL_S = 1.0
ATTITUDE_INTERVAL_S = 0.25
REBOOT_DOWNTIME_S = 1.0  # silent, deaf, after a reboot
SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01 00:00 UTC
SIGNING_TICKS_PER_S = 100_000  # 10 us units

# --- flight behaviour (ArduCopter / PX4 defaults) ----------------------------------------------
TAKEOFF_DONE_M = 0.2  # within this of the take-off altitude the climb is complete
LANDED_HEIGHT_M = 0.05  # at most this above the ground and not climbing: landed
AIRBORNE_HEIGHT_M = 0.3
LAND_SPEED_HIGH_MPS = 1.5  # ArduCopter LAND_SPEED_HIGH (0: WPNAV_SPEED_DN 150 cm/s)
LAND_SPEED_LOW_MPS = 0.5  # ArduCopter LAND_SPEED 50 cm/s
LAND_ALT_LOW_M = 10.0  # ArduCopter LAND_ALT_LOW 1000 cm
WPNAV_SPEED_MPS = 10.0
RTL_ALT_ARDUPILOT_M = 15.0  # RTL_ALT 1500 cm
RTL_ALT_PX4_M = 30.0
RTL_LOITER_S = 5.0  # ArduCopter RTL_LOIT_TIME
RTL_ARRIVED_M = 1.0
PX4_TAKEOFF_ALT_M = 2.5  # MIS_TAKEOFF_ALT
OFFBOARD_MAX_GAP_S = 0.5  # PX4 needs the setpoint stream above 2 Hz ...
OFFBOARD_STREAM_S = 1.0  # ... for about a second before OFFBOARD is accepted
YAW_SLEW_RAD_S = math.radians(90.0)
AUTO_YAW_MIN_SPEED_MPS = 1.0  # yaw ignored: face the direction of travel above this speed
FORCE_DISARM_MAGIC = 21196.0

# --- SET_POSITION_TARGET_LOCAL_NED type_mask bits (set = ignore) -------------------------------
POS_BITS = 0b111
VEL_BITS = 0b111000
YAW_BIT = 1024
YAW_RATE_BIT = 2048

ARDUPILOT_FRAMES = frozenset(
    {
        M.MAV_FRAME_LOCAL_NED,
        M.MAV_FRAME_LOCAL_OFFSET_NED,
        M.MAV_FRAME_BODY_NED,
        M.MAV_FRAME_BODY_OFFSET_NED,
    }
)
PX4_FRAMES = frozenset({M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED})

# Messages a vehicle acts on, with the offset of target_system in the payload (None: no
# target). Everything else is skipped from the header alone, before any decoding.
HANDLED_TARGET_OFFSET: dict[int, int | None] = {
    M.MAVLINK_MSG_ID_SET_MODE: 4,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: 2,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: 0,
    M.MAVLINK_MSG_ID_PARAM_SET: 4,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: 0,
    M.MAVLINK_MSG_ID_MISSION_COUNT: 2,
    M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: 0,
    M.MAVLINK_MSG_ID_COMMAND_INT: 34,
    M.MAVLINK_MSG_ID_COMMAND_LONG: 30,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: 50,
    M.MAVLINK_MSG_ID_TIMESYNC: 16,
}

# Streams a peer may set with MAV_CMD_SET_MESSAGE_INTERVAL, and their default interval
# (seconds; 0 = off). GLOBAL_POSITION_INT's default is StubConfig.telemetry_rate_hz.
STREAM_DEFAULTS_S: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: HEARTBEAT_INTERVAL_S,
    M.MAVLINK_MSG_ID_SYS_STATUS: SYS_STATUS_INTERVAL_S,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: GPS_RAW_INTERVAL_S,
    M.MAVLINK_MSG_ID_ATTITUDE: ATTITUDE_INTERVAL_S,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: EXTENDED_SYS_STATE_INTERVAL_S,
}
REQUESTABLE = frozenset(STREAM_DEFAULTS_S) | {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION}

SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
)


class Personality(enum.Enum):
    """Which autopilot the vehicle behaves like."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"


class FlightMode(enum.Enum):
    """Flight modes, personality-neutral; GUIDED is PX4's OFFBOARD, LOITER its AUTO.LOITER."""

    STABILIZE = "STABILIZE"
    GUIDED = "GUIDED"
    LOITER = "LOITER"
    RTL = "RTL"
    LAND = "LAND"
    BRAKE = "BRAKE"
    TAKEOFF = "TAKEOFF"  # PX4 AUTO.TAKEOFF only
    POSCTL = "POSCTL"  # PX4 only


class Readiness(enum.Enum):
    """How far the boot-time checks have come (measured: not one moment)."""

    NO_ESTIMATE = 0  # GUIDED accepted, arming refused: "PreArm: Need Position Estimate"
    ESTIMATE = 1  # arming accepted, NAV_TAKEOFF refused (ArduPilot)
    READY = 2  # arming and take-off accepted


class Guidance(enum.Enum):
    """What the position/velocity controller is doing."""

    IDLE = "idle"  # on the ground
    HOLD = "hold"  # hover: stop horizontally, hold altitude
    VELOCITY = "velocity"
    POSITION = "position"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL_CLIMB = "rtl-climb"
    RTL_RETURN = "rtl-return"
    RTL_LOITER = "rtl-loiter"


ARDUPILOT_MODES: dict[int, FlightMode] = {
    0: FlightMode.STABILIZE,
    4: FlightMode.GUIDED,
    5: FlightMode.LOITER,
    6: FlightMode.RTL,
    9: FlightMode.LAND,
    17: FlightMode.BRAKE,
}
ARDUPILOT_NAMES = {FlightMode.STABILIZE: "STABILIZE", FlightMode.GUIDED: "GUIDED",
                   FlightMode.LOITER: "LOITER", FlightMode.RTL: "RTL", FlightMode.LAND: "LAND",
                   FlightMode.BRAKE: "BRAKE"}

PX4_MAIN_MANUAL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 1, 3, 4, 6
PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_RTL, PX4_SUB_LAND = 2, 3, 5, 6
PX4_MODES: dict[tuple[int, int], FlightMode] = {
    (PX4_MAIN_MANUAL, 0): FlightMode.STABILIZE,
    (PX4_MAIN_POSCTL, 0): FlightMode.POSCTL,
    (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF): FlightMode.TAKEOFF,
    (PX4_MAIN_AUTO, PX4_SUB_LOITER): FlightMode.LOITER,
    (PX4_MAIN_AUTO, PX4_SUB_RTL): FlightMode.RTL,
    (PX4_MAIN_AUTO, PX4_SUB_LAND): FlightMode.LAND,
    (PX4_MAIN_OFFBOARD, 0): FlightMode.GUIDED,
}
PX4_NAMES = {FlightMode.STABILIZE: "MANUAL", FlightMode.POSCTL: "POSCTL",
             FlightMode.TAKEOFF: "TAKEOFF", FlightMode.LOITER: "HOLD", FlightMode.RTL: "RTL",
             FlightMode.LAND: "LAND", FlightMode.GUIDED: "OFFBOARD"}

ARMABLE = {
    Personality.ARDUPILOT: frozenset({FlightMode.STABILIZE, FlightMode.GUIDED, FlightMode.LOITER}),
    Personality.PX4: frozenset(
        {FlightMode.STABILIZE, FlightMode.POSCTL, FlightMode.LOITER, FlightMode.GUIDED,
         FlightMode.TAKEOFF}
    ),
}
NEEDS_POSITION = frozenset(
    {FlightMode.LOITER, FlightMode.RTL, FlightMode.BRAKE, FlightMode.POSCTL, FlightMode.TAKEOFF}
)
# Modes in which the vehicle holds position and ignores setpoints when airborne.
HOLDING_MODES = frozenset(
    {FlightMode.LOITER, FlightMode.BRAKE, FlightMode.POSCTL, FlightMode.STABILIZE}
)


def px4_custom_mode(main: int, sub: int) -> int:
    """PX4's custom_mode word: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


def load_signing_key(text_or_bytes: bytes) -> bytes:
    """A signing key file's content: 32 raw bytes or 64 hex characters (whitespace ignored)."""
    if len(text_or_bytes) == 32:
        return bytes(text_or_bytes)
    s = text_or_bytes.strip()
    if len(s) == 64:
        try:
            return bytes.fromhex(s.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ValueError("a signing key is 32 raw bytes or 64 hex characters")


@dataclass
class Peer:
    """One link partner: its codec (parser + encoder) and its stream schedule."""

    key: PeerKey
    mav: mavlink.MAVLink
    intervals: dict[int, float]
    due: dict[int, float] = field(default_factory=dict)
    next_due: float = 0.0
    # With a signing key: frames are split and their signatures checked before pymavlink.
    splitter: mc.FrameSplitter | None = None


# Leading params a command turns into ints or intervals (they must be finite).
INT_PARAMS: dict[int, int] = {
    M.MAV_CMD_SET_MESSAGE_INTERVAL: 2, M.MAV_CMD_REQUEST_MESSAGE: 1, M.MAV_CMD_DO_SET_MODE: 3,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: 1,
}


@dataclass
class Counters:
    """What happened to incoming traffic (tests and diagnostics)."""

    received: int = 0
    skipped: int = 0  # not for us, or a message we never act on
    bad_signature: int = 0
    unsigned_rejected: int = 0
    bad_data: int = 0
    setpoints: int = 0
    setpoints_dropped: int = 0


class Vehicle:
    """A MAVLink 2 autopilot (component 1) with ArduCopter or PX4 behaviour; see module doc."""

    def __init__(
        self,
        system_id: int,
        world: World,
        index: int,
        stub: StubConfig,
        faults: FaultConfig | None = None,
        *,
        start_s: float = 0.0,
        personality: Personality | None = None,
        signing_key: bytes | None = None,
        wall_clock_offset_s: float = 0.0,
    ) -> None:
        self.system_id = system_id
        self.world = world
        self.index = index
        self.cfg = stub
        self.faults = faults or FaultConfig()
        self.personality = personality or Personality(stub.autopilot)
        self.signing_key = signing_key
        self.wall_clock_offset_s = wall_clock_offset_s
        self.start_s = start_s
        self.counters = Counters()
        self.peers: dict[PeerKey, Peer] = {}
        self._outbox: list[tuple[PeerKey, bytes]] = []
        f = self.faults
        self._in = DelayLine(f, f.loss_in_pct, fault_rng(f.seed, system_id, 0))
        self._out = DelayLine(f, f.loss_out_pct, fault_rng(f.seed, system_id, 1))
        self._gps = GpsFaults(f, fault_rng(f.seed, system_id, 2))
        self._rebooted_by_fault = False
        self._next_link_id = 0
        self.reboots = 0
        self.statustexts: list[str] = []  # every STATUSTEXT sent (tests, logs)
        self._boot(start_s)

    # ------------------------------------------------------------------ state (one place)

    def _boot(self, now_s: float) -> None:
        """Fresh autopilot state: disarmed, boot mode, readiness re-run."""
        self.boot_s = now_s
        self.readiness = Readiness.NO_ESTIMATE
        self.armed = False
        self.mode = (
            FlightMode.STABILIZE if self.personality is Personality.ARDUPILOT else FlightMode.LOITER
        )
        self.guidance = Guidance.IDLE
        self.landed_state = M.MAV_LANDED_STATE_ON_GROUND
        self.armed_s = 0.0
        self.took_off = False
        self.home_enu: np.ndarray | None = None
        self.ekf_origin_enu: np.ndarray | None = None
        self.yaw = 0.0  # rad, clockwise from north
        self._yaw_target: float | None = None
        self._yaw_rate = 0.0
        self._auto_yaw = True
        self._last_tick_s = now_s
        self.last_setpoint_s = -math.inf
        self._stream_start_s = -math.inf  # PX4: when the current setpoint stream began
        self._sp_timed_out = False
        self._takeoff_alt = 0.0
        self._hold_alt = 0.0
        self._rtl_alt = 0.0
        self._rtl_loiter_until = 0.0
        self._down_until = -math.inf
        self.params = self._default_params()
        self._apply_guidance()

    def _default_params(self) -> dict[str, float]:
        c = self.cfg
        if self.personality is Personality.ARDUPILOT:
            return {
                "SYSID_THISMAV": float(self.system_id),
                "GUID_TIMEOUT": c.guided_timeout_s,
                "DISARM_DELAY": c.disarm_without_takeoff_s,
                "RTL_ALT": RTL_ALT_ARDUPILOT_M * 100.0,
                "WPNAV_SPEED": WPNAV_SPEED_MPS * 100.0,
                "LAND_SPEED": LAND_SPEED_LOW_MPS * 100.0,
            }
        return {
            "MAV_SYS_ID": float(self.system_id),
            "COM_OF_LOSS_T": c.offboard_loss_s,
            "COM_DISARM_PRFLT": c.disarm_without_takeoff_s,
            "MIS_TAKEOFF_ALT": PX4_TAKEOFF_ALT_M,
            "RTL_RETURN_ALT": RTL_ALT_PX4_M,
        }

    @property
    def _guided_timeout_s(self) -> float:
        return self.params.get("GUID_TIMEOUT", self.cfg.guided_timeout_s)

    @property
    def _offboard_loss_s(self) -> float:
        return self.params.get("COM_OF_LOSS_T", self.cfg.offboard_loss_s)

    @property
    def _disarm_delay_s(self) -> float:
        key = "DISARM_DELAY" if self.personality is Personality.ARDUPILOT else "COM_DISARM_PRFLT"
        return self.params.get(key, self.cfg.disarm_without_takeoff_s)

    def _set_readiness(self, now_s: float) -> None:
        age = now_s - self.boot_s
        if self.readiness is Readiness.NO_ESTIMATE and age >= self.cfg.position_estimate_s:
            # The EKF origin (and home, until arming moves it) is where the estimate began.
            self.readiness = Readiness.ESTIMATE
            here = self.world.pos[self.index].copy()
            self.ekf_origin_enu = here
            self.home_enu = here.copy()
        takeoff_ready = (
            self.cfg.takeoff_ready_s if self.personality is Personality.ARDUPILOT else 0.0
        )
        if self.readiness is Readiness.ESTIMATE and age >= takeoff_ready:
            self.readiness = Readiness.READY

    def _set_mode(self, mode: FlightMode, now_s: float) -> None:
        """Enter ``mode``: the guidance it implies is chosen here and nowhere else."""
        self.mode = mode
        pos = self.world.pos[self.index]
        if not self.armed:
            self.guidance = Guidance.IDLE
        elif mode is FlightMode.LAND:
            self.guidance = Guidance.LAND
        elif mode is FlightMode.RTL:
            home = self.home_enu if self.home_enu is not None else pos
            rtl_alt_m = (
                self.params.get("RTL_ALT", RTL_ALT_ARDUPILOT_M * 100.0) / 100.0
                if self.personality is Personality.ARDUPILOT
                else self.params.get("RTL_RETURN_ALT", RTL_ALT_PX4_M)
            )
            self._rtl_alt = max(float(pos[2]), float(home[2]) + rtl_alt_m)
            self.guidance = Guidance.RTL_CLIMB
        elif mode is FlightMode.TAKEOFF:
            self.guidance = Guidance.TAKEOFF
        elif self.landed_state == M.MAV_LANDED_STATE_ON_GROUND:
            self.guidance = Guidance.IDLE
        else:
            self.guidance = Guidance.HOLD
            self._hold_alt = float(pos[2])
        self._apply_guidance()

    def _arm(self, now_s: float) -> None:
        self.armed = True
        self.armed_s = now_s
        self.took_off = False
        self.home_enu = self.world.pos[self.index].copy()  # home moves to where it arms
        self._set_mode(self.mode, now_s)

    def _disarm(self, now_s: float, reason: str) -> None:
        self.armed = False
        self.guidance = Guidance.IDLE
        self._statustext(reason, M.MAV_SEVERITY_INFO)
        self._apply_guidance()

    def _set_guidance(self, g: Guidance) -> None:
        self.guidance = g
        self._apply_guidance()

    def _apply_guidance(self) -> None:
        """Write the current guidance into the world's target arrays for this body."""
        w, i = self.world, self.index
        pos = w.pos[i]
        g = self.guidance
        w.motors[i] = self.armed
        w.h_use_pos[i] = False
        w.h_vel[i] = 0.0
        w.h_speed[i] = WPNAV_SPEED_MPS
        w.v_use_pos[i] = False
        w.v_vel[i] = 0.0
        if g is Guidance.HOLD:
            w.v_use_pos[i] = True
            w.v_pos[i] = self._hold_alt
        elif g is Guidance.TAKEOFF:
            w.v_use_pos[i] = True
            w.v_pos[i] = self._takeoff_alt
        elif g is Guidance.LAND:
            h = float(pos[2] - w.ground[i])
            w.v_vel[i] = -(LAND_SPEED_HIGH_MPS if h > LAND_ALT_LOW_M else LAND_SPEED_LOW_MPS)
        elif g in (Guidance.RTL_CLIMB, Guidance.RTL_RETURN, Guidance.RTL_LOITER):
            w.v_use_pos[i] = True
            w.v_pos[i] = self._rtl_alt
            if g is not Guidance.RTL_CLIMB and self.home_enu is not None:
                w.h_use_pos[i] = True
                w.h_pos[i] = self.home_enu[:2]

    # ------------------------------------------------------------------ I/O surface

    def add_peer(self, key: PeerKey) -> Peer:
        """Start talking to ``key`` (a link whose far end is known); idempotent."""
        peer = self.peers.get(key)
        if peer is not None:
            return peer
        mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=1)
        mav.robust_parsing = True  # bad bytes become BAD_DATA messages instead of exceptions
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = self._next_link_id & 0xFF
            mav.signing.timestamp = self._signing_now(self._last_tick_s)
            self._next_link_id += 1
        peer = Peer(key=key, mav=mav, intervals=self._default_intervals())
        if self.signing_key is not None:
            peer.splitter = mc.FrameSplitter(mc.KNOWN_IDS)
        peer.next_due = self._last_tick_s
        self.peers[key] = peer
        return peer

    def remove_peer(self, key: PeerKey) -> None:
        """Forget ``key`` (TCP connection closed)."""
        self.peers.pop(key, None)

    def receive_bytes(self, data: bytes, now_s: float, peer: PeerKey) -> None:
        """Feed bytes that arrived from ``peer`` at ``now_s`` (whole datagrams or stream chunks)."""
        if self._in.active:
            self._in.push(now_s, now_s - self.start_s, peer, data)
            for key, d in self._in.pop_due(now_s):
                self._process(d, now_s, key)
        else:
            self._process(data, now_s, peer)

    def outgoing(self) -> list[tuple[PeerKey, bytes]]:
        """Take the packets ready to send, each with the peer it is for."""
        out, self._outbox = self._outbox, []
        return out

    def tick(self, now_s: float) -> None:
        """Run timers, mode logic and telemetry up to ``now_s`` (after the world stepped)."""
        dt = max(0.0, now_s - self._last_tick_s)
        self._last_tick_s = now_s
        if self._in.active:
            for key, d in self._in.pop_due(now_s):
                self._process(d, now_s, key)
        if (
            not self._rebooted_by_fault
            and self.faults.reboot_at_s >= 0.0
            and now_s - self.start_s >= self.faults.reboot_at_s
        ):
            self._rebooted_by_fault = True
            self.reboot(now_s)
        if now_s < self._down_until:
            return
        if self.readiness is not Readiness.READY:
            self._set_readiness(now_s)
        self._update_flight(now_s)
        self._update_yaw(dt)
        for peer in self.peers.values():
            if now_s >= peer.next_due:
                self._send_streams(peer, now_s)
        if self._out.active:
            self._outbox.extend(self._out.pop_due(now_s))

    def reboot(self, now_s: float) -> None:
        """Power-cycle: on the ground where it is, fresh state, silent for REBOOT_DOWNTIME_S."""
        self.reboots += 1
        p = self.world.pos[self.index].copy()
        p[2] = self.world.ground[self.index]
        self.world.teleport(self.index, p)
        self._in.clear()
        self._out.clear()
        self._boot(now_s + REBOOT_DOWNTIME_S)
        self._down_until = now_s + REBOOT_DOWNTIME_S
        self._last_tick_s = now_s
        for peer in self.peers.values():
            peer.intervals = self._default_intervals()
            peer.due.clear()
            peer.next_due = self._down_until

    # ------------------------------------------------------------------ derived state

    @property
    def mode_name(self) -> str:
        """The mode as the personality names it (GUIDED, OFFBOARD, HOLD, ...)."""
        names = ARDUPILOT_NAMES if self.personality is Personality.ARDUPILOT else PX4_NAMES
        return names.get(self.mode, self.mode.value)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode in the personality's encoding."""
        if self.personality is Personality.ARDUPILOT:
            for num, m in ARDUPILOT_MODES.items():
                if m is self.mode:
                    return num
            return 0
        for (main, sub), m in PX4_MODES.items():
            if m is self.mode:
                return px4_custom_mode(main, sub)
        return 0

    def height_m(self) -> float:
        """Height above this vehicle's ground."""
        return float(self.world.pos[self.index, 2] - self.world.ground[self.index])

    def relative_alt_m(self) -> float:
        """Height above home (0 before home exists)."""
        home = self.home_enu
        z = float(self.world.pos[self.index, 2])
        return z - float(home[2]) if home is not None else z - float(self.world.ground[self.index])

    # ------------------------------------------------------------------ flight logic

    def _update_flight(self, now_s: float) -> None:
        w, i = self.world, self.index
        h = float(w.pos[i, 2] - w.ground[i])
        vz = float(w.vel[i, 2])
        g = self.guidance
        # Landed state.
        if self.armed and h > AIRBORNE_HEIGHT_M:
            self.took_off = True
        on_ground = h <= LANDED_HEIGHT_M and vz <= 0.05 and g is not Guidance.TAKEOFF
        if on_ground:
            self.landed_state = M.MAV_LANDED_STATE_ON_GROUND
        elif g is Guidance.TAKEOFF:
            self.landed_state = M.MAV_LANDED_STATE_TAKEOFF
        elif g is Guidance.LAND or (g is Guidance.RTL_LOITER and now_s > self._rtl_loiter_until):
            self.landed_state = M.MAV_LANDED_STATE_LANDING
        else:
            self.landed_state = M.MAV_LANDED_STATE_IN_AIR
        if not self.armed:
            return
        # Touchdown and auto-disarm.
        if g is Guidance.LAND and on_ground and (self.took_off or h <= LANDED_HEIGHT_M):
            self._disarm(now_s, "Disarming motors: landed")
            return
        idle = on_ground and g in (Guidance.IDLE, Guidance.HOLD)
        if idle and not self.took_off and now_s - self.armed_s >= self._disarm_delay_s:
            self._disarm(now_s, "Disarming motors: auto disarm")
            return
        if on_ground and self.took_off and g in (Guidance.IDLE, Guidance.HOLD):
            # Came down some other way: treat like a fresh arming (disarms after the delay).
            self.took_off = False
            self.armed_s = now_s
        # Guidance progress.
        if g is Guidance.TAKEOFF and abs(float(w.pos[i, 2]) - self._takeoff_alt) < TAKEOFF_DONE_M:
            self._hold_alt = self._takeoff_alt
            if self.mode is FlightMode.TAKEOFF:  # PX4: AUTO.TAKEOFF ends in AUTO.LOITER
                self._set_mode(FlightMode.LOITER, now_s)
            self._set_guidance(Guidance.HOLD)
        elif g is Guidance.LAND:
            self._apply_guidance()  # the descent rate depends on height
        elif g is Guidance.RTL_CLIMB and float(w.pos[i, 2]) >= self._rtl_alt - TAKEOFF_DONE_M:
            self._set_guidance(Guidance.RTL_RETURN)
        elif g is Guidance.RTL_RETURN and self.home_enu is not None:
            d = float(np.hypot(*(w.pos[i, :2] - self.home_enu[:2])))
            if d < RTL_ARRIVED_M and float(np.hypot(*w.vel[i, :2])) < 0.3:
                self._rtl_loiter_until = now_s + RTL_LOITER_S
                self._set_guidance(Guidance.RTL_LOITER)
        elif g is Guidance.RTL_LOITER and now_s >= self._rtl_loiter_until:
            self._set_guidance(Guidance.LAND)
        elif (
            g is Guidance.VELOCITY
            and not self._sp_timed_out
            and self.personality is Personality.ARDUPILOT
            and now_s - self.last_setpoint_s > self._guided_timeout_s
        ):
            # GUID_TIMEOUT: the velocity target is zeroed; the vehicle brakes and stops.
            self._sp_timed_out = True
            w.h_vel[i] = 0.0
            w.v_vel[i] = 0.0
        if (
            self.personality is Personality.PX4
            and self.mode is FlightMode.GUIDED
            and now_s - self.last_setpoint_s > self._offboard_loss_s
        ):
            self._statustext("Failsafe: offboard signal lost, holding", M.MAV_SEVERITY_WARNING)
            self._set_mode(FlightMode.LOITER, now_s)

    def _update_yaw(self, dt: float) -> None:
        if dt <= 0.0 or not self.armed:
            return
        target: float | None = None
        if self._yaw_target is not None:
            target = self._yaw_target
        elif self._yaw_rate:
            self.yaw = _wrap(self.yaw + self._yaw_rate * dt)
            return
        elif self._auto_yaw:
            v = self.world.vel[self.index]
            if math.hypot(v[0], v[1]) > AUTO_YAW_MIN_SPEED_MPS:
                target = math.atan2(v[0], v[1])
        if target is not None:
            err = _wrap(target - self.yaw)
            step = YAW_SLEW_RAD_S * dt
            self.yaw = _wrap(self.yaw + max(-step, min(step, err)))

    # ------------------------------------------------------------------ receive path

    def _process(self, data: bytes, now_s: float, key: PeerKey) -> None:
        if now_s < self._down_until:
            return
        peer = self.peers.get(key) or self.add_peer(key)
        mav = peer.mav
        if peer.splitter is not None:
            data = self._verified(peer.splitter, data)
            if not data:
                return
        if mav.buf_len() == 0 and data[:1] == b"\xfd":
            data = self._prefilter(data)
            if not data:
                return
        msgs = mav.parse_buffer(data)
        if not msgs:
            return
        for msg in msgs:
            self._handle(msg, now_s, peer)

    def _verified(self, sp: mc.FrameSplitter, data: bytes) -> bytes:
        """Whole frames whose signature is ours (or unsigned, for pymavlink to refuse).

        pymavlink records a stream's timestamp before it checks the signature: one forged
        frame with a far-future timestamp would make it refuse the genuine sender for good.
        """
        assert self.signing_key is not None
        sp.feed(data)
        keep: list[bytes] = []
        while (fr := sp.next_frame()) is not None:
            if not mc.frame_crc_ok(fr, mavlink.mavlink_map[fr.msgid].crc_extra):
                self.counters.bad_data += 1
                sp.reject(fr)  # it may be garbage that looked like a header: rescan
                continue
            if fr.signed and not mc.signature_valid(fr.data, self.signing_key):
                self.counters.bad_signature += 1
                continue
            keep.append(fr.data)
        self.counters.bad_data += sp.counters.garbage_bytes  # bytes between frames
        sp.counters.garbage_bytes = 0
        return b"".join(keep)

    def _prefilter(self, data: bytes) -> bytes:
        """Keep only whole MAVLink 2 frames we act on that are addressed to us (header peek)."""
        keep: list[bytes] = []
        n = len(data)
        pos = 0
        own = self.system_id
        while pos < n:
            if data[pos] != 0xFD or pos + 10 > n:
                keep.append(data[pos:])  # not a clean v2 frame: let the parser judge it
                break
            plen = data[pos + 1]
            end = pos + 12 + plen + (13 if data[pos + 2] & 1 else 0)
            if end > n:  # truncated: the header lies about the length; the parser judges it
                keep.append(data[pos:])
                break
            msgid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
            off = HANDLED_TARGET_OFFSET.get(msgid, -1)
            if off == -1:
                self.counters.skipped += 1
            else:
                tgt = data[pos + 10 + off] if off is not None and off < plen else 0
                if tgt in (0, own):
                    keep.append(data[pos:end])
                else:
                    self.counters.skipped += 1
            pos = end
        return b"".join(keep)

    def _handle(self, msg: mavlink.MAVLink_message, now_s: float, peer: Peer) -> None:
        mid = msg.get_msgId()
        if mid < 0:  # BAD_DATA (robust parsing): bad CRC, bad or missing signature
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                raw = bytes(getattr(msg, "data", b""))
                if len(raw) > 2 and raw[0] == 0xFD and raw[2] & 1:
                    self.counters.bad_signature += 1
                else:
                    self.counters.unsigned_rejected += 1
            else:
                self.counters.bad_data += 1
            return
        self.counters.received += 1
        tgt = getattr(msg, "target_system", 0)
        if tgt not in (0, self.system_id):
            self.counters.skipped += 1
            return
        tcomp = getattr(msg, "target_component", 0)
        if tcomp not in (0, 1) and mid != M.MAVLINK_MSG_ID_TIMESYNC:
            self.counters.skipped += 1
            return
        if mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            self._on_setpoint(msg, now_s)
        elif mid == M.MAVLINK_MSG_ID_COMMAND_LONG:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                 msg.param7)
            self._on_command(msg.command, p, now_s, peer, msg)
        elif mid == M.MAVLINK_MSG_ID_COMMAND_INT:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7,
                 msg.z)
            self._on_command(msg.command, p, now_s, peer, msg)
        elif mid == M.MAVLINK_MSG_ID_SET_MODE:
            result = self._request_mode_word(msg.custom_mode, now_s)
            self._ack(peer, msg, M.MAVLINK_MSG_ID_SET_MODE, result)
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            names = list(self.params)
            for idx, name in enumerate(names):
                self._send_param(peer, name, idx, len(names))
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            names = list(self.params)
            pid = _param_id(msg.param_id)
            if msg.param_index >= 0 and msg.param_index < len(names):
                pid = names[msg.param_index]
            if pid in self.params:
                self._send_param(peer, pid, names.index(pid), len(names))
        elif mid == M.MAVLINK_MSG_ID_PARAM_SET:
            pid = _param_id(msg.param_id)
            if pid in self.params and math.isfinite(msg.param_value):
                self.params[pid] = float(msg.param_value)
                names = list(self.params)
                self._send_param(peer, pid, names.index(pid), len(names))
        elif mid == M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            self._send(peer, peer.mav.mission_count_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))
        elif mid == M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
            self._send(peer, peer.mav.mission_ack_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), M.MAV_MISSION_ACCEPTED,
                msg.mission_type))
        elif mid == M.MAVLINK_MSG_ID_MISSION_COUNT:
            self._send(peer, peer.mav.mission_ack_encode(
                msg.get_srcSystem(), msg.get_srcComponent(), M.MAV_MISSION_UNSUPPORTED,
                msg.mission_type))
        elif mid == M.MAVLINK_MSG_ID_TIMESYNC and msg.tc1 == 0:
            # This pymavlink's TIMESYNC has no target fields: (tc1, ts1) only.
            self._send(peer, peer.mav.timesync_encode(int((now_s - self.boot_s) * 1e9), msg.ts1))
        else:
            self.counters.skipped += 1

    # ------------------------------------------------------------------ setpoints

    def _accepts_setpoints(self) -> bool:
        if self.mode is not FlightMode.GUIDED or not self.armed:
            return False
        if self.personality is Personality.PX4:
            return True  # OFFBOARD flies from the ground too
        flying = self.took_off or self.height_m() > LANDED_HEIGHT_M
        return flying or self.guidance is Guidance.TAKEOFF

    def _on_setpoint(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        self.counters.setpoints += 1
        frames = ARDUPILOT_FRAMES if self.personality is Personality.ARDUPILOT else PX4_FRAMES
        mask = msg.type_mask
        has_pos = not mask & POS_BITS
        has_vel = not mask & VEL_BITS
        used = (msg.x, msg.y, msg.z) if has_pos else (msg.vx, msg.vy, msg.vz)
        angles = (msg.yaw, msg.yaw_rate)
        if msg.coordinate_frame not in frames or not (has_pos or has_vel) \
                or not all(math.isfinite(x) for x in (*used, *angles)):
            # NaN or inf would poison the shared physics state of every vehicle.
            self.counters.setpoints_dropped += 1
            return
        # PX4 judges the stream whatever the mode: OFFBOARD needs it running first.
        if now_s - self.last_setpoint_s > OFFBOARD_MAX_GAP_S:
            self._stream_start_s = now_s
        self.last_setpoint_s = now_s
        if not self._accepts_setpoints():
            self.counters.setpoints_dropped += 1
            return
        w, i = self.world, self.index
        frame = msg.coordinate_frame
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)

        def rot(x: float, y: float) -> tuple[float, float]:  # body/NED (x fwd, y right) -> N, E
            return (cy * x - sy * y, sy * x + cy * y) if body else (x, y)

        # Yaw: an absolute heading, a rate, or (both ignored) the autopilot's own choice.
        self._yaw_target = None if mask & YAW_BIT else float(msg.yaw)
        self._yaw_rate = 0.0 if mask & YAW_RATE_BIT else float(msg.yaw_rate)
        self._auto_yaw = bool(mask & YAW_BIT and mask & YAW_RATE_BIT)
        if self._yaw_target is not None and body:
            self._yaw_target = _wrap(self.yaw + self._yaw_target)
        if has_pos:
            n, e = rot(msg.x, msg.y)
            # LOCAL_NED is relative to the EKF origin; the OFFSET and BODY frames to here.
            origin = self.ekf_origin_enu
            local = frame == M.MAV_FRAME_LOCAL_NED and origin is not None
            base = origin if local and origin is not None else w.pos[i]
            w.h_use_pos[i] = True
            w.h_pos[i] = (float(base[0]) + e, float(base[1]) + n)
            w.h_speed[i] = WPNAV_SPEED_MPS
            w.v_use_pos[i] = True
            w.v_pos[i] = float(base[2]) - msg.z
            self.guidance = Guidance.POSITION
        else:
            vn, ve = rot(msg.vx, msg.vy)
            w.h_use_pos[i] = False
            w.h_vel[i] = (ve, vn)
            w.v_use_pos[i] = False
            w.v_vel[i] = -msg.vz
            self.guidance = Guidance.VELOCITY
        w.motors[i] = True
        self._sp_timed_out = False

    # ------------------------------------------------------------------ commands

    def _on_command(
        self,
        command: int,
        p: tuple[float, ...],
        now_s: float,
        peer: Peer,
        msg: mavlink.MAVLink_message,
    ) -> None:
        result = RESULT_UNSUPPORTED
        after: list[int] = []
        if not all(math.isfinite(x) for x in p[: INT_PARAMS.get(command, 0)]):
            # Those params become ints, modes or intervals: NaN and inf would raise or stall
            # streams. Others may be NaN (MAVSDK sends NaN for unused params).
            self._ack(peer, msg, command, RESULT_DENIED)
            return
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(peer, int(p[0]), p[1], now_s)
        elif command == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            result = RESULT_ACCEPTED if mid in REQUESTABLE else RESULT_DENIED
            if result == RESULT_ACCEPTED:
                after.append(mid)
        elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = RESULT_ACCEPTED
            after.append(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif command == M.MAV_CMD_GET_HOME_POSITION:
            result = RESULT_ACCEPTED if self.home_enu is not None else RESULT_FAILED
            if self.home_enu is not None:
                after.append(M.MAVLINK_MSG_ID_HOME_POSITION)
        elif command == M.MAV_CMD_DO_SET_MODE:
            result = self._request_mode_params(p, now_s)
        elif command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._request_arm(p[0] >= 0.5, p[1] == FORCE_DISARM_MAGIC, now_s)
        elif command == M.MAV_CMD_NAV_TAKEOFF:
            result = self._request_takeoff(p[6], now_s)
        elif command == M.MAV_CMD_NAV_LAND:
            result = self._request_simple_mode(FlightMode.LAND, now_s)
        elif command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self._request_simple_mode(FlightMode.RTL, now_s)
        elif command == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if int(p[0]) == 1 and not self.armed:
                self._ack(peer, msg, command, RESULT_ACCEPTED)
                self.reboot(now_s)
                return
            result = RESULT_DENIED if int(p[0]) == 1 else RESULT_UNSUPPORTED
        self._ack(peer, msg, command, result)
        for mid in after:
            self._send_message(peer, mid, now_s)

    def _refuse(self, text: str) -> int:
        self._statustext(text, M.MAV_SEVERITY_CRITICAL)
        ardupilot = self.personality is Personality.ARDUPILOT
        return RESULT_FAILED if ardupilot else RESULT_DENIED

    def _request_arm(self, arm: bool, force: bool, now_s: float) -> int:
        if not arm:
            if not self.armed:
                return RESULT_ACCEPTED
            if self.landed_state != M.MAV_LANDED_STATE_ON_GROUND and not force:
                return self._refuse("Disarm: vehicle is flying")
            self._disarm(now_s, "Disarming motors")
            return RESULT_ACCEPTED
        if self.armed:
            return RESULT_ACCEPTED
        if self.readiness is Readiness.NO_ESTIMATE:
            if self.personality is Personality.ARDUPILOT:
                return self._refuse("PreArm: Need Position Estimate")
            return self._refuse("Arming denied: no valid position estimate")
        if self.mode not in ARMABLE[self.personality]:
            return self._refuse("Arm: Mode not armable")
        self._arm(now_s)
        self._statustext("Arming motors", M.MAV_SEVERITY_INFO)
        return RESULT_ACCEPTED

    def _request_takeoff(self, alt_param: float, now_s: float) -> int:
        home = self.home_enu
        if self.personality is Personality.ARDUPILOT:
            if self.mode is not FlightMode.GUIDED or not self.armed or home is None:
                return RESULT_FAILED
            if self.readiness is not Readiness.READY:
                return RESULT_FAILED  # measured: refused for a while after arming works
            if self.took_off or not math.isfinite(alt_param) or alt_param <= 0.0:
                return RESULT_FAILED
            self._takeoff_alt = float(home[2]) + alt_param  # param7: metres above home
            self.took_off = False
            self._set_guidance(Guidance.TAKEOFF)
            return RESULT_ACCEPTED
        if not self.armed or home is None:
            return self._refuse("Takeoff denied: disarmed")
        if math.isfinite(alt_param):
            # PX4: param7 is AMSL; convert with the home's true AMSL altitude.
            home_amsl = float(self.world.frame.to_geodetic(home)[2])
            self._takeoff_alt = float(home[2]) + (alt_param - home_amsl)
        else:
            self._takeoff_alt = float(home[2]) + self.params["MIS_TAKEOFF_ALT"]
        self._set_mode(FlightMode.TAKEOFF, now_s)
        return RESULT_ACCEPTED

    def _request_simple_mode(self, mode: FlightMode, now_s: float) -> int:
        if mode in NEEDS_POSITION and self.readiness is Readiness.NO_ESTIMATE:
            return self._refuse("Flight mode change failed")
        self._set_mode(mode, now_s)
        return RESULT_ACCEPTED

    def _request_mode_params(self, p: tuple[float, ...], now_s: float) -> int:
        if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return RESULT_UNSUPPORTED
        if self.personality is Personality.ARDUPILOT:
            return self._request_mode_word(int(p[1]), now_s)
        return self._request_mode_word(px4_custom_mode(int(p[1]), int(p[2])), now_s)

    def _request_mode_word(self, custom_mode: int, now_s: float) -> int:
        if self.personality is Personality.ARDUPILOT:
            mode = ARDUPILOT_MODES.get(custom_mode)
        else:
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            mode = PX4_MODES.get((main, sub if main == PX4_MAIN_AUTO else 0))
        if mode is None:
            return self._refuse("Flight mode change failed")
        if mode is FlightMode.GUIDED and self.personality is Personality.PX4:
            now_streaming = now_s - self.last_setpoint_s <= OFFBOARD_MAX_GAP_S
            if not now_streaming or now_s - self._stream_start_s < OFFBOARD_STREAM_S:
                self._statustext("Offboard denied: no setpoint stream", M.MAV_SEVERITY_WARNING)
                return RESULT_DENIED
        if mode is FlightMode.TAKEOFF:
            return self._request_takeoff(math.nan, now_s)
        if mode is self.mode:
            return RESULT_ACCEPTED
        return self._request_simple_mode(mode, now_s)

    def _set_interval(self, peer: Peer, mid: int, interval_us: float, now_s: float) -> int:
        if mid not in STREAM_DEFAULTS_S:
            return RESULT_DENIED
        if interval_us < 0:
            peer.intervals[mid] = 0.0
        elif interval_us == 0:
            peer.intervals[mid] = self._default_intervals()[mid]
        else:
            peer.intervals[mid] = interval_us / 1e6
        peer.due[mid] = now_s
        peer.next_due = now_s
        return RESULT_ACCEPTED

    # ------------------------------------------------------------------ send path

    def _default_intervals(self) -> dict[int, float]:
        d = dict(STREAM_DEFAULTS_S)
        d[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = 1.0 / self.cfg.telemetry_rate_hz
        return d

    def _signing_now(self, now_s: float) -> int:
        wall = now_s + self.wall_clock_offset_s - SIGNING_EPOCH_UNIX_S
        return max(0, int(wall * SIGNING_TICKS_PER_S))

    def _send(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        mav = peer.mav
        if self.signing_key is not None:
            mav.signing.timestamp = max(mav.signing.timestamp, self._signing_now(self._last_tick_s))
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        if self._out.active:
            self._out.push(self._last_tick_s, self._last_tick_s - self.start_s, peer.key, data)
            self._outbox.extend(self._out.pop_due(self._last_tick_s))
        else:
            self._outbox.append((peer.key, data))

    def _ack(self, peer: Peer, msg: mavlink.MAVLink_message, command: int, result: int) -> None:
        self._send(peer, peer.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _statustext(self, text: str, severity: int) -> None:
        self.statustexts.append(text)
        for peer in self.peers.values():
            self._send(peer, peer.mav.statustext_encode(severity, text.encode()[:50]))

    def _send_param(self, peer: Peer, name: str, index: int, count: int) -> None:
        self._send(peer, peer.mav.param_value_encode(
            name.encode(), self.params[name], M.MAV_PARAM_TYPE_REAL32, count, index))

    def _send_streams(self, peer: Peer, now_s: float) -> None:
        nxt = math.inf
        for mid, interval in peer.intervals.items():
            if interval <= 0.0:
                continue
            due = peer.due.get(mid, now_s)
            if now_s >= due:
                self._send_message(peer, mid, now_s)
                # Keep the phase (no drift) unless we fell a whole interval behind.
                due = due + interval if now_s - due < interval else now_s + interval
                peer.due[mid] = due
            nxt = min(nxt, due)
        peer.next_due = nxt

    def _send_message(self, peer: Peer, mid: int, now_s: float) -> None:
        enc = peer.mav
        tb = int((now_s - self.boot_s) * 1000.0) & 0xFFFFFFFF
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            self._send(peer, self._global_position_int(enc, tb, now_s))
        elif mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            self._send(peer, self._heartbeat(enc))
        elif mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            health = SENSORS if self.readiness is not Readiness.NO_ESTIMATE else (
                SENSORS & ~M.MAV_SYS_STATUS_SENSOR_GPS)
            self._send(peer, enc.sys_status_encode(
                SENSORS, SENSORS, health, 200, 12600, 0, 100, 0, 0, 0, 0, 0, 0))
        elif mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self._send(peer, enc.extended_sys_state_encode(
                M.MAV_VTOL_STATE_UNDEFINED, self.landed_state))
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE:
            yaw_rate = self._yaw_rate if self._yaw_target is None else 0.0
            self._send(peer, enc.attitude_encode(tb, 0.0, 0.0, _wrap(self.yaw), 0.0, 0.0, yaw_rate))
        elif mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            self._send(peer, self._gps_raw(enc, now_s))
        elif mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if self.ekf_origin_enu is not None:
                w, i = self.world, self.index
                d = w.pos[i] - self.ekf_origin_enu
                v = w.vel[i]
                self._send(peer, enc.local_position_ned_encode(
                    tb, float(d[1]), float(d[0]), float(-d[2]), float(v[1]), float(v[0]),
                    float(-v[2])))
        elif mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            if self.home_enu is not None:
                self._send(peer, self._home_position(enc))
        elif mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send(peer, self._autopilot_version(enc))

    def _heartbeat(self, enc: mavlink.MAVLink) -> mavlink.MAVLink_message:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode in (FlightMode.GUIDED, FlightMode.RTL, FlightMode.LAND, FlightMode.TAKEOFF):
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        autopilot = (
            M.MAV_AUTOPILOT_ARDUPILOTMEGA
            if self.personality is Personality.ARDUPILOT
            else M.MAV_AUTOPILOT_PX4
        )
        return enc.heartbeat_encode(M.MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode, status)

    def _reported(self, now_s: float) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) as the GPS reports it: truth plus configured faults."""
        lat, lon, alt = self.world.geodetic()
        i = self.index
        la, lo, al = float(lat[i]), float(lon[i]), float(alt[i])
        if self._gps.active:
            off = self._gps.offset(now_s)
            dlat, dlon = enu_offset_to_degrees(la, float(off[0]), float(off[1]))
            la, lo, al = la + dlat, lo + dlon, al + float(off[2])
        return la, lo, al

    def _global_position_int(
        self, enc: mavlink.MAVLink, tb: int, now_s: float
    ) -> mavlink.MAVLink_message:
        w, i = self.world, self.index
        hdg = round(math.degrees(self.yaw) * 100.0) % 36000
        if self.readiness is Readiness.NO_ESTIMATE:
            return enc.global_position_int_encode(tb, 0, 0, 0, 0, 0, 0, 0, hdg)
        la, lo, al = self._reported(now_s)
        v = w.vel[i]
        return enc.global_position_int_encode(
            tb,
            round(la * 1e7),
            round(lo * 1e7),
            round(al * 1000.0),
            round(self.relative_alt_m() * 1000.0),
            _cm(v[1]),
            _cm(v[0]),
            _cm(-v[2]),
            hdg,
        )

    def _gps_raw(self, enc: mavlink.MAVLink, now_s: float) -> mavlink.MAVLink_message:
        t_us = int((now_s - self.boot_s) * 1e6)
        if self.readiness is Readiness.NO_ESTIMATE:
            return enc.gps_raw_int_encode(t_us, M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535,
                                          65535, 65535, 0)
        la, lo, al = self._reported(now_s)
        v = self.world.vel[self.index]
        speed = math.hypot(v[0], v[1])
        cog = round(math.degrees(math.atan2(v[0], v[1])) * 100.0) % 36000
        return enc.gps_raw_int_encode(t_us, M.GPS_FIX_TYPE_3D_FIX, round(la * 1e7),
                                      round(lo * 1e7), round(al * 1000.0), 80, 120,
                                      int(speed * 100.0), cog, 12)

    def _home_position(self, enc: mavlink.MAVLink) -> mavlink.MAVLink_message:
        home = self.home_enu
        assert home is not None
        lat, lon, alt = self.world.frame.to_geodetic(home)
        origin = self.ekf_origin_enu if self.ekf_origin_enu is not None else home
        d = home - origin
        return enc.home_position_encode(
            round(float(lat) * 1e7), round(float(lon) * 1e7),
            round(float(alt) * 1000.0), float(d[1]), float(d[0]), float(-d[2]),
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    def _autopilot_version(self, enc: mavlink.MAVLink) -> mavlink.MAVLink_message:
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        )
        # flight_sw_version: major, minor, patch, release type (255 official).
        sw = (4 << 24) | (7 << 16) | (0 << 8) | 255
        if self.personality is Personality.PX4:
            sw = (1 << 24) | (15 << 16) | (0 << 8) | 255
        return enc.autopilot_version_encode(
            caps, sw, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, self.system_id)


def _wrap(a: float) -> float:
    """Angle into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _cm(v: float) -> int:
    """m/s -> int16 cm/s, saturated."""
    return max(-32768, min(32767, round(v * 100.0)))


def _param_id(raw: object) -> str:
    s = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return s.split("\0", 1)[0]

