"""All simulated bodies: one vectorised PointMassFleet plus each vehicle's guidance target.

Vehicles (sitl_stub.vehicle) write what their autopilot wants into the guidance arrays at
their index; ``World.step`` turns those targets into velocity commands for every vehicle at
once and steps the physics, so nothing per-vehicle runs in Python at the physics rate except
the cheap state machines' ``tick``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.config import GeoPoint
from companion.geodesy import EnuFrame
from companion.geometry.shapes import ShapeIndex, Shapes, circles_violation
from sitl_stub.kinematics import PointMassFleet, VehicleModel

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Position loop (ArduPilot-style sqrt controller): linear gain near the target, constant
# deceleration further away, so position targets are approached without overshoot.
POS_GAIN_PER_S = 0.5
POS_DECEL_MPS2 = 1.0
ALT_GAIN_PER_S = 0.8
ALT_DECEL_MPS2 = 1.0
MAX_DT_S = 0.1  # a stalled event loop must not teleport vehicles
GROUND_EPS_M = 1e-6


def approach_speed(dist: FloatArray, gain: float, decel: float) -> FloatArray:
    """Speed towards a target ``dist`` away: k*d near it, sqrt(2*a*d) shaped further out."""
    d = np.abs(dist)
    linear = decel / (gain * gain)
    return np.where(d <= linear, gain * d, np.sqrt(2.0 * decel * np.maximum(d - 0.5 * linear, 0.0)))


class World:
    """N bodies in one ENU frame, with ground heights and per-vehicle guidance targets."""

    def __init__(
        self, frame: EnuFrame, start_enu: FloatArray, model: VehicleModel | None = None
    ) -> None:
        start = np.array(start_enu, dtype=np.float64).reshape(-1, 3)
        n = start.shape[0]
        self.frame = frame
        self.fleet = PointMassFleet(start, model)
        self.model = self.fleet.model
        self.ground: FloatArray = start[:, 2].copy()  # flat ground at each start's height
        # Guidance: horizontal either a velocity (h_use_pos False) or a position to approach;
        # vertical likewise; motors off means no thrust at all (on the ground: nothing moves).
        self.h_use_pos: BoolArray = np.zeros(n, dtype=bool)
        self.h_vel: FloatArray = np.zeros((n, 2))
        self.h_pos: FloatArray = start[:, :2].copy()
        self.h_speed: FloatArray = np.full(n, self.model.max_speed_mps)
        self.v_use_pos: BoolArray = np.zeros(n, dtype=bool)
        self.v_vel: FloatArray = np.zeros(n)
        self.v_pos: FloatArray = start[:, 2].copy()
        self.motors: BoolArray = np.zeros(n, dtype=bool)
        self.t_s = 0.0
        self._started = False
        self._geo_t = -1.0
        self._lat: FloatArray = np.zeros(n)
        self._lon: FloatArray = np.zeros(n)
        self._alt: FloatArray = np.zeros(n)
        # Hazards (obstacle disks, polygons, the fence): a body in one is in danger. Nothing
        # stops it (the stub is not the safety net); entries are counted for the judge.
        self._disk_c: FloatArray = np.zeros((0, 2))
        self._disk_r: FloatArray = np.zeros(0)
        self._shapes: ShapeIndex | None = None
        self.in_danger: BoolArray = np.zeros(n, dtype=bool)
        self.danger_entries: NDArray[np.int64] = np.zeros(n, dtype=np.int64)

    def set_hazards(self, centers: FloatArray, radii: FloatArray, shapes: Shapes | None = None) -> None:
        """The danger areas: disks (centres (M, 2), radii (M,)) and polygons / the fence."""
        self._disk_c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
        self._disk_r = np.asarray(radii, dtype=np.float64).reshape(-1)
        self._shapes = None if shapes is None or shapes.empty else ShapeIndex(shapes)
        self.in_danger = self.danger()

    def danger(self) -> BoolArray:
        """True where a body is inside an obstacle's disk or polygon, or outside the fence."""
        xy = self.fleet.pos[:, :2]
        out = circles_violation(xy, self._disk_c, self._disk_r)
        if self._shapes is not None:
            out |= self._shapes.violation(xy)
        return out

    @property
    def n(self) -> int:
        """Number of bodies."""
        return self.fleet.n

    @property
    def pos(self) -> FloatArray:
        """True ENU positions (N, 3)."""
        return self.fleet.pos

    @property
    def vel(self) -> FloatArray:
        """True ENU velocities (N, 3)."""
        return self.fleet.vel

    def commands(self) -> FloatArray:
        """Velocity commands (N, 3) ENU that the guidance targets ask for right now."""
        pos = self.fleet.pos
        cmd = np.zeros((self.n, 3))
        err = self.h_pos - pos[:, :2]
        dist = np.hypot(err[:, 0], err[:, 1])
        speed = np.minimum(approach_speed(dist, POS_GAIN_PER_S, POS_DECEL_MPS2), self.h_speed)
        unit = err / np.maximum(dist, 1e-9)[:, None]
        cmd[:, :2] = np.where(self.h_use_pos[:, None], unit * speed[:, None], self.h_vel)
        verr = self.v_pos - pos[:, 2]
        vs = np.sign(verr) * approach_speed(verr, ALT_GAIN_PER_S, ALT_DECEL_MPS2)
        cmd[:, 2] = np.where(self.v_use_pos, vs, self.v_vel)
        # Motors off: no thrust; in the air it drops at the model's descent limit.
        off = ~self.motors
        cmd[off, :2] = 0.0
        cmd[off, 2] = -self.model.max_descent_mps
        return cmd

    def step(self, now_s: float) -> float:
        """Advance the physics to ``now_s`` (first call only sets the clock); return dt used."""
        if not self._started:
            self._started = True
            self.t_s = now_s
            return 0.0
        dt = min(max(now_s - self.t_s, 0.0), MAX_DT_S)
        self.t_s = now_s
        if dt <= 0.0:
            return 0.0
        self.fleet.step(self.commands(), dt)
        # The ground: nothing sinks into it; a body resting on it has no vertical speed.
        pos, vel = self.fleet.pos, self.fleet.vel
        below = pos[:, 2] < self.ground + GROUND_EPS_M
        if below.any():
            pos[below, 2] = self.ground[below]
            vel[below, 2] = np.maximum(vel[below, 2], 0.0)
            idle = below & (~self.motors | (vel[:, 2] <= 0.0))
            vel[idle, :2] = 0.0  # friction: a landed multirotor does not slide
        if self._disk_r.size or self._shapes is not None:
            now = self.danger()
            self.danger_entries += now & ~self.in_danger
            self.in_danger = now
        return dt

    def geodetic(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """True (lat_deg, lon_deg, alt_m AMSL) of every body, computed once per physics step."""
        if self._geo_t != self.t_s:
            self._lat, self._lon, self._alt = self.frame.to_geodetic(self.fleet.pos)
            self._geo_t = self.t_s
        return self._lat, self._lon, self._alt

    def teleport(self, index: int, pos_enu: FloatArray) -> None:
        """Put one body at ``pos_enu`` at rest, motors off (reboot, tests)."""
        self.fleet.set_state(index, pos_enu)
        self.motors[index] = False
        self.h_use_pos[index] = False
        self.h_vel[index] = 0.0
        self.v_use_pos[index] = False
        self.v_vel[index] = 0.0
        self._geo_t = -1.0

    def origin(self) -> GeoPoint:
        """The ENU origin."""
        return self.frame.origin
