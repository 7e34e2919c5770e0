"""What every simulated autopilot shares, the small interface each personality implements, and
the vehicle state it acts on (``VehicleState``, ``Peer``).

A personality (``sitl_stub.ardupilot.ArduCopter``, ``sitl_stub.px4.Px4``) owns everything that
differs between autopilots: mode numbers and their encoding, which commands it accepts and
how it reads their params, take-off semantics, default stream rates, timeouts and refusals.
``sitl_stub.vehicle.Vehicle`` owns the protocol plumbing and calls the personality at a handful
of points; the flight controller (``sitl_stub.flight``) is the same body for both.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from companion.config import StubConfig
from sitl_stub.faults import GpsFaults
from sitl_stub.flight import Flight
from sitl_stub.modes import FlightMode, Personality, Readiness
from sitl_stub.wire import FrameEncoder, Template
from sitl_stub.world import World

__all__ = ["NEEDS_POSITION", "RESULT_ACCEPTED", "RESULT_DENIED", "RESULT_FAILED",
           "RESULT_UNSUPPORTED", "SENSORS", "Autopilot", "Command", "FlightMode", "Missions",
           "Peer", "PeerKey", "Personality", "Readiness", "VehicleState"]

PeerKey = Hashable

M = mavlink

# COMMAND_ACK results, typed (pymavlink's constants are untyped).
RESULT_ACCEPTED: int = M.MAV_RESULT_ACCEPTED
RESULT_TEMPORARILY_REJECTED: int = M.MAV_RESULT_TEMPORARILY_REJECTED
RESULT_DENIED: int = M.MAV_RESULT_DENIED
RESULT_FAILED: int = M.MAV_RESULT_FAILED
RESULT_UNSUPPORTED: int = M.MAV_RESULT_UNSUPPORTED

# Sensors both report present, enabled and (once the estimate exists) healthy.
SENSORS: int = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
)


NEEDS_POSITION = frozenset(
    {FlightMode.LOITER, FlightMode.RTL, FlightMode.BRAKE, FlightMode.POSCTL, FlightMode.TAKEOFF}
)


@dataclass(frozen=True)
class Command:
    """A COMMAND_LONG or COMMAND_INT as the autopilot sees it.

    ``p`` holds params 1-7; for COMMAND_INT params 5 and 6 are already degrees (x, y * 1e-7).
    ``frame`` is COMMAND_INT's frame; a COMMAND_LONG carries none (None).
    """

    command: int
    p: tuple[float, float, float, float, float, float, float]
    frame: int | None
    msg: Any  # the pymavlink message (source ids for the ack)

    @property
    def finite(self) -> bool:
        """True if no param is NaN or infinite."""
        return all(math.isfinite(x) for x in self.p)


@dataclass
class Peer:
    """One link partner: its codec (parser + encoder) and its stream schedule."""

    key: PeerKey
    mav: mavlink.MAVLink
    enc: FrameEncoder
    intervals: dict[int, float]
    due: dict[int, float] = field(default_factory=dict)
    next_due: float = 0.0
    # With a signing key: frames are split and their signatures checked before pymavlink.
    splitter: mc.FrameSplitter | None = None
    # ADSB_VEHICLE on request (ArduPilot): the next aircraft of the list, when the list began.
    adsb_index: int = 0
    adsb_list_start_s: float = -math.inf


class Missions(Protocol):
    """The vehicle's mission storage as the receive path and the telemetry use it."""

    def handle(self, msg: Any, peer: Peer, now_s: float) -> bool:
        """Take a mission-protocol message (True: it was one)."""

    def mission_current(self, enc: Any) -> Any:
        """MISSION_CURRENT, encoded with ``enc``."""


class VehicleState(Protocol):
    """The vehicle state a personality and the vehicle's parts (receive, telemetry, missions)
    act on: sitl_stub.vehicle.Vehicle implements it; they never import that module."""

    mode: FlightMode
    readiness: Readiness
    home_enu: np.ndarray[Any, Any] | None
    ekf_origin_enu: np.ndarray[Any, Any] | None
    boot_s: float
    last_setpoint_s: float
    stream_start_s: float
    signing_key: bytes | None

    # Parts it is made of (never replaced from outside).
    @property
    def system_id(self) -> int: ...
    @property
    def world(self) -> World: ...
    @property
    def index(self) -> int: ...
    @property
    def cfg(self) -> StubConfig: ...
    @property
    def ap(self) -> Autopilot: ...
    @property
    def flight(self) -> Flight: ...
    @property
    def missions(self) -> Missions: ...
    @property
    def gps(self) -> GpsFaults: ...
    @property
    def peers(self) -> dict[PeerKey, Peer]: ...
    @property
    def params(self) -> dict[str, float]: ...

    @property
    def armed(self) -> bool:
        """Motors armed."""

    def relative_alt_m(self) -> float:
        """Height above home."""

    def home_amsl_m(self) -> float:
        """Home's altitude above mean sea level."""

    def set_mode(self, mode: FlightMode, now_s: float) -> None:
        """Enter ``mode``."""

    def disarm(self, reason: str) -> None:
        """Disarm, telling every peer why."""

    def refuse(self, text: str) -> int:
        """Say why a command is refused; the personality's refusal result."""

    def request_mode_word(self, custom_mode: int, now_s: float) -> int:
        """A mode change asked in the personality's encoding; the COMMAND_ACK result."""

    def on_command(self, c: Command, now_s: float, peer: Peer) -> None:
        """Carry out (or refuse) a command and acknowledge it."""

    def send(self, peer: Peer, msg: Any) -> None:
        """Queue one message to ``peer``."""

    def ack(self, peer: Peer, msg: Any, command: int, result: int) -> None:
        """COMMAND_ACK for ``msg`` to ``peer``."""

    def statustext(self, text: str, severity: int) -> None:
        """STATUSTEXT to every peer."""

    def next_adsb(self, peer: Peer, now_s: float) -> Any:
        """The next ADSB_VEHICLE of the on-request stream for ``peer`` (None: nothing now)."""


class Autopilot:
    """One autopilot's rules. Subclasses fill in the class attributes and override hooks."""

    kind: Personality
    mav_autopilot: int
    boot_mode: FlightMode
    setpoint_frames: frozenset[int]
    armable: frozenset[FlightMode]
    refusal: int  # the result a refused command gets (with a STATUSTEXT)
    takeoff_ready_s: float  # NAV_TAKEOFF refused until this long after boot
    version_word: int  # AUTOPILOT_VERSION flight_sw_version
    truncate_payloads = True  # MAVLink 2 trailing-zero truncation on streamed messages
    # A setpoint stream with gaps above this starts over (PX4 needs > 2 Hz for OFFBOARD).
    setpoint_gap_s: float = 0.5
    # The request an upload into the vehicle uses for each item (sitl_stub.missions).
    mission_request_id: int = 51  # MISSION_REQUEST_INT
    # Item 0 of the mission is home (ArduPilot): MISSION_CURRENT's total leaves it out, as the
    # MAVLink definition of the field says and ArduPilot's send_mission_current does.
    mission_home_item: bool = False
    # ADSB_VEHICLE only on a peer that asked for it (SET_MESSAGE_INTERVAL 246), one aircraft per
    # message, each list at most once a second (ArduPilot's AP_ADSB::send_adsb_vehicle; its
    # MAVn_ADSB rate is 0). False: every report forwarded to every peer.
    adsb_on_request: bool = False
    # MISSION_CURRENT's total with no mission (PX4: UINT16_MAX, measured).
    mission_empty_total: int = 0

    def __init__(self, cfg: StubConfig) -> None:
        self.cfg = cfg
        self.fillers: dict[int, Template] = {}

    def reset(self) -> None:
        """Forget per-flight state (boot, reboot)."""

    # --- modes ------------------------------------------------------------------------
    def custom_mode(self, mode: FlightMode) -> int:
        """HEARTBEAT custom_mode for ``mode``."""
        raise NotImplementedError

    def mode_name(self, mode: FlightMode) -> str:
        """The mode as this autopilot names it."""
        return mode.value

    def decode_mode(self, custom_mode: int) -> FlightMode | None:
        """The mode a SET_MODE custom_mode word asks for (None: no such mode)."""
        raise NotImplementedError

    def mode_word(self, p: tuple[float, ...]) -> int:
        """The custom_mode word DO_SET_MODE's params 2 (and 3) ask for."""
        raise NotImplementedError

    def can_enter(self, v: VehicleState, mode: FlightMode, now_s: float) -> int:
        """RESULT_ACCEPTED if ``mode`` may be entered now, else the refusal (STATUSTEXT sent)."""
        return RESULT_ACCEPTED

    # --- parameters, streams ----------------------------------------------------------
    def default_params(self, system_id: int) -> dict[str, float]:
        """The parameters it serves (name -> value); setting them changes behaviour."""
        raise NotImplementedError

    def stream_defaults(self) -> dict[int, float]:
        """Message id -> default interval (s) on every new link; 0 = not streamed."""
        raise NotImplementedError

    def streamable(self) -> frozenset[int]:
        """Message ids SET_MESSAGE_INTERVAL may turn on or change."""
        return frozenset(self.stream_defaults()) | frozenset(self.fillers)

    def sys_status_bits(self, v: VehicleState) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) sensor bits."""
        health = SENSORS if v.readiness is not Readiness.NO_ESTIMATE else (
            SENSORS & ~M.MAV_SYS_STATUS_SENSOR_GPS)
        return SENSORS, SENSORS, health

    # --- behaviour ----------------------------------------------------------------------
    def disarm_delay_s(self, params: dict[str, float]) -> float:
        """Armed on the ground without a take-off: disarmed after this long."""
        raise NotImplementedError

    def rtl_alt_m(self, params: dict[str, float]) -> float:
        """RTL return altitude above home."""
        raise NotImplementedError

    def accepts_setpoints(self, v: VehicleState) -> bool:
        """True if SET_POSITION_TARGET_LOCAL_NED moves the vehicle now."""
        raise NotImplementedError

    def arm_refusal(self, v: VehicleState) -> str:
        """Why arming is refused now ('' if it may arm)."""
        raise NotImplementedError

    def refuse_arm(self, v: VehicleState, why: str) -> int:
        """The answer to an arm command refused for ``why`` (STATUSTEXT and ``refusal``)."""
        return v.refuse(why)

    def unknown_mode(self, v: VehicleState, custom_mode: int) -> int:
        """The answer to a mode word that names no mode (ArduPilot: "No such mode N", refused)."""
        return v.refuse(f"No such mode {custom_mode}")

    def takeoff(self, v: VehicleState, c: Command, now_s: float) -> int:
        """MAV_CMD_NAV_TAKEOFF as this autopilot reads its params."""
        raise NotImplementedError

    def command(self, v: VehicleState, peer: Peer, c: Command, now_s: float) -> int | None:
        """Commands only this autopilot knows; None: not one of them (UNSUPPORTED)."""
        return None

    def message(self, v: VehicleState, peer: Peer, msg: Any, now_s: float) -> bool:
        """Messages only this autopilot handles; False: not one of them."""
        return False

    def on_takeoff_done(self, v: VehicleState, now_s: float) -> None:
        """The take-off climb reached its altitude."""

    def tick(self, v: VehicleState, now_s: float) -> None:
        """Timers only this autopilot runs (GUID_TIMEOUT, COM_OF_LOSS_T, ...)."""
