"""The stub's vocabulary of autopilot states: which autopilot, its flight modes, its boot-time
readiness (personality-neutral; the personalities map them to their own numbers)."""

from __future__ import annotations

import enum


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
