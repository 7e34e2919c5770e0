"""The flight controller every personality shares: guidance targets, landed state and yaw.

``Flight`` turns what the autopilot decided (a mode's guidance, a take-off altitude, a
setpoint) into targets in the shared ``World`` at ``index``, and reports progress (take-off
done, touchdown, auto-disarm due). It knows nothing of MAVLink or of which autopilot it is.
"""

from __future__ import annotations

import enum
import math

import numpy as np
from numpy.typing import NDArray

from sitl_stub.modes import FlightMode
from sitl_stub.world import World

FloatArray = NDArray[np.float64]

TAKEOFF_DONE_M = 0.2  # within this of the take-off altitude the climb is complete
LANDED_HEIGHT_M = 0.05  # at most this above the ground and not climbing: landed
AIRBORNE_HEIGHT_M = 0.3
LAND_SPEED_HIGH_MPS = 1.5  # ArduCopter LAND_SPEED_HIGH (0: WPNAV_SPEED_DN 150 cm/s)
LAND_SPEED_LOW_MPS = 0.5  # ArduCopter LAND_SPEED 50 cm/s
LAND_ALT_LOW_M = 10.0  # ArduCopter LAND_ALT_LOW 1000 cm
WPNAV_SPEED_MPS = 10.0  # ArduCopter WPNAV_SPEED 1000 cm/s: position targets, RTL
RTL_LOITER_S = 5.0  # ArduCopter RTL_LOIT_TIME 5000 ms
RTL_ARRIVED_M = 1.0
YAW_SLEW_RAD_S = math.radians(90.0)
AUTO_YAW_MIN_SPEED_MPS = 1.0  # yaw ignored: face the direction of travel above this speed

# MAV_LANDED_STATE
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 1, 2, 3, 4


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


class Event(enum.Enum):
    """What ``Flight.update`` reports to the autopilot."""

    TAKEOFF_DONE = "takeoff-done"
    LANDED = "landed"  # touchdown in LAND: disarm
    AUTO_DISARM = "auto-disarm"  # armed on the ground too long without a take-off


class Flight:
    """Guidance and landed state of one body in the shared World."""

    def __init__(self, world: World, index: int) -> None:
        self.world = world
        self.index = index
        self._home: FloatArray | None = None
        self.reset(0.0)

    def reset(self, now_s: float) -> None:
        """Disarmed, on the ground, no targets."""
        self.armed = False
        self.armed_s = now_s
        self.guidance = Guidance.IDLE
        self.landed_state = ON_GROUND
        self.took_off = False
        self.takeoff_alt = 0.0
        self.hold_alt = 0.0
        self.rtl_alt = 0.0
        self.rtl_loiter_until = 0.0
        self.speed_mps = WPNAV_SPEED_MPS  # position-target speed (DO_CHANGE_SPEED)
        self.yaw = 0.0  # rad, clockwise from north
        self.yaw_target: float | None = None
        self.yaw_rate = 0.0
        self.auto_yaw = True
        self.sp_timed_out = False
        self.apply()

    @property
    def pos(self) -> FloatArray:
        """True ENU position of this body."""
        pos: FloatArray = self.world.pos[self.index]
        return pos

    @property
    def vel(self) -> FloatArray:
        """True ENU velocity of this body."""
        vel: FloatArray = self.world.vel[self.index]
        return vel

    def height_m(self) -> float:
        """Height above this vehicle's ground."""
        return float(self.world.pos[self.index, 2] - self.world.ground[self.index])

    def flying(self) -> bool:
        """Off the ground (or has been since arming)."""
        return self.took_off or self.height_m() > LANDED_HEIGHT_M

    # ------------------------------------------------------------------ guidance

    def enter(self, mode: FlightMode, home: FloatArray | None, rtl_alt_m: float) -> None:
        """The guidance ``mode`` implies, chosen here and nowhere else."""
        pos = self.pos
        if not self.armed:
            self.guidance = Guidance.IDLE
        elif mode is FlightMode.LAND:
            self.guidance = Guidance.LAND
        elif mode is FlightMode.RTL:
            base = home if home is not None else pos
            self.rtl_alt = max(float(pos[2]), float(base[2]) + rtl_alt_m)
            self.guidance = Guidance.RTL_CLIMB
        elif mode is FlightMode.TAKEOFF:
            self.guidance = Guidance.TAKEOFF
        elif self.landed_state == ON_GROUND:
            self.guidance = Guidance.IDLE
        else:
            self.guidance = Guidance.HOLD
            self.hold_alt = float(pos[2])
        self.apply()

    def arm(self, now_s: float) -> None:
        """Motors on (on the ground: nothing moves until a target says so)."""
        self.armed = True
        self.armed_s = now_s
        self.took_off = False

    def disarm(self) -> None:
        """Motors off."""
        self.armed = False
        self.guidance = Guidance.IDLE
        self.apply()

    def set_guidance(self, g: Guidance) -> None:
        """Switch the controller to ``g`` with the current targets."""
        self.guidance = g
        self.apply()

    def hold_here(self) -> None:
        """Stop and hold the current altitude (on the ground: stay there)."""
        self.hold_alt = float(self.pos[2])
        self.set_guidance(Guidance.HOLD)

    def climb_to(self, alt_enu_m: float) -> None:
        """Take off (vertically, where it is) to ``alt_enu_m``."""
        self.takeoff_alt = alt_enu_m
        self.took_off = False
        self.set_guidance(Guidance.TAKEOFF)

    def apply(self) -> None:
        """Write the current guidance into the world's target arrays for this body."""
        w, i = self.world, self.index
        pos = w.pos[i]
        g = self.guidance
        w.motors[i] = self.armed
        w.h_use_pos[i] = False
        w.h_vel[i] = 0.0
        w.h_speed[i] = self.speed_mps
        w.v_use_pos[i] = False
        w.v_vel[i] = 0.0
        if g is Guidance.HOLD:
            w.v_use_pos[i] = True
            w.v_pos[i] = self.hold_alt
        elif g is Guidance.TAKEOFF:
            w.v_use_pos[i] = True
            w.v_pos[i] = self.takeoff_alt
        elif g is Guidance.LAND:
            h = float(pos[2] - w.ground[i])
            w.v_vel[i] = -(LAND_SPEED_HIGH_MPS if h > LAND_ALT_LOW_M else LAND_SPEED_LOW_MPS)
        elif g in (Guidance.RTL_CLIMB, Guidance.RTL_RETURN, Guidance.RTL_LOITER):
            w.v_use_pos[i] = True
            w.v_pos[i] = self.rtl_alt
            w.h_speed[i] = WPNAV_SPEED_MPS
            self._go_home_h(g)

    def _go_home_h(self, g: Guidance) -> None:
        if g is not Guidance.RTL_CLIMB and self._home is not None:
            w, i = self.world, self.index
            w.h_use_pos[i] = True
            w.h_pos[i] = self._home[:2]

    def set_home(self, home: FloatArray | None) -> None:
        """Where RTL returns to."""
        self._home = home

    def go_to(self, enu: tuple[float, float, float]) -> None:
        """Fly to a position target (ENU) at ``speed_mps``."""
        w, i = self.world, self.index
        w.h_use_pos[i] = True
        w.h_pos[i] = (enu[0], enu[1])
        w.h_speed[i] = self.speed_mps
        w.v_use_pos[i] = True
        w.v_pos[i] = enu[2]
        w.motors[i] = True
        self.guidance = Guidance.POSITION
        self.sp_timed_out = False

    def fly_velocity(self, ve: float, vn: float, vu: float) -> None:
        """Fly a velocity target (ENU m/s) until the next target."""
        w, i = self.world, self.index
        w.h_use_pos[i] = False
        w.h_vel[i] = (ve, vn)
        w.v_use_pos[i] = False
        w.v_vel[i] = vu
        w.motors[i] = True
        self.guidance = Guidance.VELOCITY
        self.sp_timed_out = False

    def zero_velocity(self) -> None:
        """The velocity target is zeroed (ArduCopter GUID_TIMEOUT): brake and stop."""
        w, i = self.world, self.index
        self.sp_timed_out = True
        w.h_vel[i] = 0.0
        w.v_vel[i] = 0.0

    # ------------------------------------------------------------------ progress

    def update(self, now_s: float, disarm_delay_s: float) -> Event | None:
        """Landed state and guidance progress after the world stepped."""
        w, i = self.world, self.index
        h = float(w.pos[i, 2] - w.ground[i])
        vz = float(w.vel[i, 2])
        g = self.guidance
        if self.armed and h > AIRBORNE_HEIGHT_M:
            self.took_off = True
        on_ground = h <= LANDED_HEIGHT_M and vz <= 0.05 and g is not Guidance.TAKEOFF
        if on_ground:
            self.landed_state = ON_GROUND
        elif g is Guidance.TAKEOFF:
            self.landed_state = TAKING_OFF
        elif g is Guidance.LAND or (g is Guidance.RTL_LOITER and now_s > self.rtl_loiter_until):
            self.landed_state = LANDING
        else:
            self.landed_state = IN_AIR
        if not self.armed:
            return None
        if g is Guidance.LAND and on_ground and (self.took_off or h <= LANDED_HEIGHT_M):
            return Event.LANDED
        idle = on_ground and g in (Guidance.IDLE, Guidance.HOLD)
        if idle and not self.took_off and now_s - self.armed_s >= disarm_delay_s:
            return Event.AUTO_DISARM
        if on_ground and self.took_off and g in (Guidance.IDLE, Guidance.HOLD):
            # Came down some other way: treat like a fresh arming (disarms after the delay).
            self.took_off = False
            self.armed_s = now_s
        if g is Guidance.TAKEOFF and abs(float(w.pos[i, 2]) - self.takeoff_alt) < TAKEOFF_DONE_M:
            self.hold_alt = self.takeoff_alt
            self.set_guidance(Guidance.HOLD)
            return Event.TAKEOFF_DONE
        if g is Guidance.LAND:
            self.apply()  # the descent rate depends on height
        elif g is Guidance.RTL_CLIMB and float(w.pos[i, 2]) >= self.rtl_alt - TAKEOFF_DONE_M:
            self.set_guidance(Guidance.RTL_RETURN)
        elif g is Guidance.RTL_RETURN and self._home is not None:
            d = float(np.hypot(*(w.pos[i, :2] - self._home[:2])))
            if d < RTL_ARRIVED_M and float(np.hypot(*w.vel[i, :2])) < 0.3:
                self.rtl_loiter_until = now_s + RTL_LOITER_S
                self.set_guidance(Guidance.RTL_LOITER)
        elif g is Guidance.RTL_LOITER and now_s >= self.rtl_loiter_until:
            self.set_guidance(Guidance.LAND)
        return None

    def update_yaw(self, dt: float) -> None:
        """Turn towards the yaw target, at the yaw rate, or to face the direction of travel."""
        if dt <= 0.0 or not self.armed:
            return
        target: float | None = None
        if self.yaw_target is not None:
            target = self.yaw_target
        elif self.yaw_rate:
            self.yaw = wrap(self.yaw + self.yaw_rate * dt)
            return
        elif self.auto_yaw:
            v = self.vel
            if math.hypot(v[0], v[1]) > AUTO_YAW_MIN_SPEED_MPS:
                target = math.atan2(v[0], v[1])
        if target is not None:
            err = wrap(target - self.yaw)
            step = YAW_SLEW_RAD_S * dt
            self.yaw = wrap(self.yaw + max(-step, min(step, err)))


def wrap(a: float) -> float:
    """Angle into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
