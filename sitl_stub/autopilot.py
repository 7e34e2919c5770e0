"""What every simulated autopilot shares, and the small interface each personality implements.

A personality (``sitl_stub.ardupilot.ArduCopter``, ``sitl_stub.px4.Px4``) owns everything that
differs between autopilots: mode numbers and their encoding, which commands it accepts and
how it reads their params, take-off semantics, default stream rates, timeouts and refusals.
``sitl_stub.vehicle.Vehicle`` owns the protocol plumbing and calls the personality at a handful
of points; the flight controller (``sitl_stub.flight``) is the same body for both.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import StubConfig
from sitl_stub.wire import Template

if TYPE_CHECKING:
    from sitl_stub.vehicle import Peer, Vehicle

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

    NO_ESTIMATE = 0  # GUIDED accepted, arming refused: "Arm: Need Position Estimate"
    ESTIMATE = 1  # arming accepted, NAV_TAKEOFF refused (ArduPilot)
    READY = 2  # arming and take-off accepted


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

    def can_enter(self, v: Vehicle, mode: FlightMode, now_s: float) -> int:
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

    def sys_status_bits(self, v: Vehicle) -> tuple[int, int, int]:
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

    def accepts_setpoints(self, v: Vehicle) -> bool:
        """True if SET_POSITION_TARGET_LOCAL_NED moves the vehicle now."""
        raise NotImplementedError

    def arm_refusal(self, v: Vehicle) -> str:
        """Why arming is refused now ('' if it may arm)."""
        raise NotImplementedError

    def refuse_arm(self, v: Vehicle, why: str) -> int:
        """The answer to an arm command refused for ``why`` (STATUSTEXT and ``refusal``)."""
        return v.refuse(why)

    def unknown_mode(self, v: Vehicle, custom_mode: int) -> int:
        """The answer to a mode word that names no mode (ArduPilot: "No such mode N", refused)."""
        return v.refuse(f"No such mode {custom_mode}")

    def takeoff(self, v: Vehicle, c: Command, now_s: float) -> int:
        """MAV_CMD_NAV_TAKEOFF as this autopilot reads its params."""
        raise NotImplementedError

    def command(self, v: Vehicle, peer: Peer, c: Command, now_s: float) -> int | None:
        """Commands only this autopilot knows; None: not one of them (UNSUPPORTED)."""
        return None

    def message(self, v: Vehicle, peer: Peer, msg: Any, now_s: float) -> bool:
        """Messages only this autopilot handles; False: not one of them."""
        return False

    def on_takeoff_done(self, v: Vehicle, now_s: float) -> None:
        """The take-off climb reached its altitude."""

    def tick(self, v: Vehicle, now_s: float) -> None:
        """Timers only this autopilot runs (GUID_TIMEOUT, COM_OF_LOSS_T, ...)."""
