"""The one point-mass vehicle model, vectorised over vehicles, shared by the stub and simulate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleModel:
    """Limits and response of a multirotor's velocity controller (SI units, ENU)."""

    max_speed_mps: float = 15.0
    max_accel_mps2: float = 2.5  # ArduCopter WPNAV_ACCEL default 250 cm/s/s
    max_climb_mps: float = 2.5
    max_descent_mps: float = 1.5
    max_vert_accel_mps2: float = 2.5
    # First-order lag of the velocity loop; with the accel cap this gives 90 % of a 5 m/s
    # step after ~2.4 s, as measured on ArduCopter 4.7 SITL.
    velocity_tau_s: float = 0.9
    # Braking (target speed along the motion below the current speed) is quicker: measured
    # 5 m/s -> below 0.2 m/s in ~2.6 s once GUID_TIMEOUT zeroes the target.
    brake_tau_s: float = 0.6
    # The altitude loop is stiffer than the horizontal one (hover holds within centimetres).
    vertical_tau_s: float = 0.3


class PointMassFleet:
    """Positions and velocities of N vehicles; ``step`` tracks commanded velocities, capped."""

    def __init__(self, pos_enu: FloatArray, model: VehicleModel | None = None) -> None:
        self.model = model or VehicleModel()
        self.pos: FloatArray = np.array(pos_enu, dtype=np.float64).reshape(-1, 3)
        self.vel: FloatArray = np.zeros_like(self.pos)

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.pos.shape[0])

    def step(self, v_cmd_enu: FloatArray, dt_s: float) -> None:
        """Advance by ``dt_s``: velocity lags ``v_cmd_enu`` (N, 3), capped in accel and speed."""
        m = self.model
        cmd = np.array(v_cmd_enu, dtype=np.float64).reshape(self.pos.shape)
        # Command saturation: what the autopilot's own limits allow.
        h = cmd[:, :2]
        hs = np.hypot(h[:, 0], h[:, 1])
        scale = np.where(hs > m.max_speed_mps, m.max_speed_mps / np.maximum(hs, 1e-12), 1.0)
        cmd[:, :2] = h * scale[:, None]
        cmd[:, 2] = np.clip(cmd[:, 2], -m.max_descent_mps, m.max_climb_mps)

        vh = self.vel[:, :2]
        braking = np.einsum("ij,ij->i", cmd[:, :2], vh) < np.einsum("ij,ij->i", vh, vh) - 1e-9
        tau = np.where(braking, m.brake_tau_s, m.velocity_tau_s)
        gain = np.minimum(1.0, dt_s / np.maximum(tau, 1e-6))
        dv = (cmd - self.vel) * gain[:, None]
        dv[:, 2] = (cmd[:, 2] - self.vel[:, 2]) * min(1.0, dt_s / max(m.vertical_tau_s, 1e-6))
        dvh = np.hypot(dv[:, 0], dv[:, 1])
        lim = m.max_accel_mps2 * dt_s
        s = np.where(dvh > lim, lim / np.maximum(dvh, 1e-12), 1.0)
        dv[:, :2] *= s[:, None]
        vl = m.max_vert_accel_mps2 * dt_s
        dv[:, 2] = np.clip(dv[:, 2], -vl, vl)
        v_old = self.vel
        self.vel = v_old + dv
        # Trapezoidal position update: exact for constant acceleration over the step.
        self.pos = self.pos + 0.5 * (v_old + self.vel) * dt_s

    def set_state(self, index: int, pos_enu: FloatArray, vel_enu: FloatArray | None = None) -> None:
        """Teleport one vehicle (reboot, tests)."""
        self.pos[index] = pos_enu
        self.vel[index] = 0.0 if vel_enu is None else vel_enu
