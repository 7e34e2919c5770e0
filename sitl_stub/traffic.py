"""Simulated manned traffic: aircraft at constant velocity, reported as ADSB_VEHICLE.

The `[[traffic]]` tables of the shared config, plus random aircraft as ArduPilot's SITL makes
them (SIM_ADSB_COUNT aircraft within SIM_ADSB_RADIUS of home at SIM_ADSB_ALT; here
`[adsb_sim]`, seeded). Every vehicle forwards every aircraft on its links, as an ArduPilot
with an ADS-B receiver does (its SRn_ADSB stream), at `[adsb_sim] rate_hz`. Sans-IO: the
server asks for the aircraft at a time and for the reports due.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import AdsbSimConfig, TrafficAircraftConfig
from companion.geodesy import EnuFrame
from companion.scenario import resolve_point

FloatArray = NDArray[np.float64]

ADSB_FLAGS_ALL_VALID = 0x01 | 0x02 | 0x04 | 0x08  # lat/lon, altitude, heading, velocity
ADSB_FLAGS_CALLSIGN = 0x10  # callsign valid
ADSB_FLAGS_SIMULATED = 0x40  # MAVLink's ADSB_FLAGS_SIMULATED: SITL sets it on its aircraft
ADSB_ALTITUDE_GEOMETRIC = 1  # ADSB_ALTITUDE_TYPE_GEOMETRIC (GNSS height above MSL)
ADSB_EMITTER_LIGHT = 1  # ADSB_EMITTER_TYPE_LIGHT
RANDOM_ICAO_BASE = 0xC00000  # random aircraft get addresses from here (unlike any real block)
SQUAWK_VFR = 1200


@dataclass(frozen=True)
class AircraftState:
    """Aircraft at one time: ICAO (K,), ENU position (K, 3) m, velocity (K, 3) m/s, callsigns."""

    icao: NDArray[np.int64]
    pos: FloatArray
    vel: FloatArray
    callsigns: tuple[str, ...]


class TrafficSim:
    """Every simulated aircraft: their state at a time and their ADSB_VEHICLE fields."""

    def __init__(self, frame: EnuFrame, aircraft: tuple[TrafficAircraftConfig, ...],
                 sim: AdsbSimConfig) -> None:
        self.frame = frame
        self.rate_hz = sim.rate_hz
        icao = [a.icao for a in aircraft]
        starts = [resolve_point(a.start, frame) for a in aircraft]
        vels = [np.array(a.velocity_enu_mps, dtype=np.float64) for a in aircraft]
        calls = [a.callsign for a in aircraft]
        rng = np.random.default_rng(sim.seed)
        for j in range(sim.count):
            # Uniform over the disk of the radius, flying a random course at the speed.
            r = sim.radius_m * math.sqrt(float(rng.random()))
            bearing = 2.0 * math.pi * float(rng.random())
            course = 2.0 * math.pi * float(rng.random())
            starts.append(np.array([r * math.sin(bearing), r * math.cos(bearing), sim.alt_m]))
            vels.append(np.array([sim.speed_mps * math.sin(course),
                                  sim.speed_mps * math.cos(course), 0.0]))
            icao.append(RANDOM_ICAO_BASE + j)
            calls.append(f"SIM{j:04d}")
        self._icao = np.array(icao, dtype=np.int64)
        self._start = np.array(starts, dtype=np.float64).reshape(-1, 3)
        self._vel = np.array(vels, dtype=np.float64).reshape(-1, 3)
        self._calls = tuple(calls)

    @property
    def k(self) -> int:
        """Number of aircraft."""
        return int(self._icao.shape[0])

    def state(self, t_s: float) -> AircraftState:
        """Every aircraft at ``t_s`` seconds since the stub started."""
        return AircraftState(self._icao, self._start + self._vel * t_s, self._vel, self._calls)

    def reports(self, t_s: float) -> list[tuple[int, ...] | tuple[int | bytes, ...]]:
        """ADSB_VEHICLE's fields (adsb_vehicle_encode's argument order) for every aircraft."""
        s = self.state(t_s)
        lat, lon, alt = self.frame.to_geodetic(s.pos)
        out: list[tuple[int, ...] | tuple[int | bytes, ...]] = []
        for k in range(self.k):
            ve, vn, vu = (float(x) for x in s.vel[k])
            speed = math.hypot(ve, vn)
            heading = math.degrees(math.atan2(ve, vn)) % 360.0
            flags = ADSB_FLAGS_ALL_VALID | ADSB_FLAGS_SIMULATED
            if s.callsigns[k]:
                flags |= ADSB_FLAGS_CALLSIGN
            out.append((
                int(s.icao[k]), round(float(lat[k]) * 1e7), round(float(lon[k]) * 1e7),
                ADSB_ALTITUDE_GEOMETRIC, round(float(alt[k]) * 1e3),
                round(heading * 100.0) % 36000, min(round(speed * 100.0), 0xFFFF),
                max(min(round(vu * 100.0), 32767), -32768), s.callsigns[k].encode("ascii")[:8],
                ADSB_EMITTER_LIGHT, 0, flags, SQUAWK_VFR,
            ))
        return out


def format_traffic_records(t_s: float, s: AircraftState) -> str:
    """The truth log's lines for the aircraft at one time (``"icao"`` marks them)."""
    parts = []
    for k in range(s.icao.shape[0]):
        e, v = s.pos[k], s.vel[k]
        parts.append(
            f'{{"t": {t_s:.3f}, "icao": {int(s.icao[k])}, "callsign": {json.dumps(s.callsigns[k])}, '
            f'"enu": [{e[0]:.3f}, {e[1]:.3f}, {e[2]:.3f}], '
            f'"vel": [{v[0]:.3f}, {v[1]:.3f}, {v[2]:.3f}]}}\n'
        )
    return "".join(parts)
