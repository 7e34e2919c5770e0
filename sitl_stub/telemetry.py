"""What a vehicle reports: the messages built from its true state, as payloads or pymavlink messages.

``payload(v, peer, mid, now_s)`` gives the bytes (framed cheaply by ``sitl_stub.wire``) or a
pymavlink message (low-rate messages, packed by pymavlink) for a message id, or None when the
vehicle has nothing to say (no estimate yet, unknown id). Personality fillers cover the rest.
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_stub import wire
from sitl_stub.autopilot import Peer, Readiness, VehicleState
from sitl_stub.faults import enu_offset_to_degrees
from sitl_stub.flight import wrap

M = mavlink
GPS_EPH_CM = 80  # GPS_RAW_INT eph/epv of a good 3D fix (SITL-like)
GPS_EPV_CM = 120
GPS_SATS = 12
BATTERY_MV = 12600  # a full 3S pack
BATTERY_PCT = 100
CPU_LOAD_PERMILLE = 200


def reported(v: VehicleState, now_s: float) -> tuple[float, float, float]:
    """(lat, lon, alt AMSL) as the GPS reports it: truth plus configured faults."""
    lat, lon, alt = v.world.geodetic()
    i = v.index
    la, lo, al = float(lat[i]), float(lon[i]), float(alt[i])
    if v.gps.active:
        off = v.gps.offset(now_s)
        dlat, dlon = enu_offset_to_degrees(la, float(off[0]), float(off[1]))
        la, lo, al = la + dlat, lo + dlon, al + float(off[2])
    return la, lo, al


def _cm(x: float) -> int:
    """m/s -> int16 cm/s, saturated."""
    return max(-32768, min(32767, round(x * 100.0)))


def global_position_int(v: VehicleState, tb: int, now_s: float) -> bytes:
    """GLOBAL_POSITION_INT: lat/lon degE7, alt mm AMSL, relative_alt mm above home, NED cm/s."""
    hdg = round(math.degrees(v.flight.yaw) * 100.0) % 36000
    if v.readiness is Readiness.NO_ESTIMATE:
        return wire.GLOBAL_POSITION_INT.pack(tb, 0, 0, 0, 0, 0, 0, 0, hdg)
    la, lo, al = reported(v, now_s)
    vel = v.flight.vel
    return wire.GLOBAL_POSITION_INT.pack(
        tb, round(la * 1e7), round(lo * 1e7), round(al * 1000.0),
        round(v.relative_alt_m() * 1000.0), _cm(vel[1]), _cm(vel[0]), _cm(-vel[2]), hdg)


def payload(v: VehicleState, peer: Peer, mid: int, now_s: float) -> bytes | Any | None:
    """The message ``mid`` as the vehicle would send it now (see module doc)."""
    f = v.flight
    since_boot = now_s - v.boot_s
    tb = int(since_boot * 1000.0) & 0xFFFFFFFF
    enc = peer.mav
    if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
        return global_position_int(v, tb, now_s)
    if mid == M.MAVLINK_MSG_ID_ATTITUDE:
        rate = f.yaw_rate if f.yaw_target is None else 0.0
        return wire.ATTITUDE.pack(tb, 0.0, 0.0, wrap(f.yaw), 0.0, 0.0, rate)
    if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
        half = 0.5 * wrap(f.yaw)
        return wire.ATTITUDE_QUATERNION.pack(tb, math.cos(half), 0.0, 0.0, math.sin(half),
                                             0.0, 0.0, 0.0)
    if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        if v.ekf_origin_enu is None:
            return None
        d = f.pos - v.ekf_origin_enu
        vel = f.vel
        return wire.LOCAL_POSITION_NED.pack(tb, float(d[1]), float(d[0]), float(-d[2]),
                                            float(vel[1]), float(vel[0]), float(-vel[2]))
    if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
        return heartbeat(v, enc)
    if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
        present, enabled, health = v.ap.sys_status_bits(v)
        return enc.sys_status_encode(present, enabled, health, CPU_LOAD_PERMILLE, BATTERY_MV,
                                     -1, BATTERY_PCT, 0, 0, 0, 0, 0, 0)
    if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        return enc.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, f.landed_state)
    if mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
        return gps_raw(v, enc, now_s)
    if mid == M.MAVLINK_MSG_ID_TIMESYNC:
        # This pymavlink's TIMESYNC has no target fields: (tc1, ts1) only.
        return enc.timesync_encode(0, int(since_boot * 1e9))
    if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
        return home_position(v, enc) if v.home_enu is not None else None
    if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return autopilot_version(v, enc)
    if mid == M.MAVLINK_MSG_ID_MISSION_CURRENT:
        return v.missions.mission_current(enc)
    if mid == M.MAVLINK_MSG_ID_ADSB_VEHICLE:
        return v.next_adsb(peer, now_s)
    t = v.ap.fillers.get(mid)
    return t.build(since_boot) if t is not None else None


def heartbeat(v: VehicleState, enc: mavlink.MAVLink) -> Any:
    """HEARTBEAT: armed and custom-mode bits, the personality's mode word."""
    from sitl_stub.autopilot import FlightMode

    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    if v.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if v.mode in (FlightMode.GUIDED, FlightMode.RTL, FlightMode.LAND, FlightMode.TAKEOFF):
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    status = M.MAV_STATE_ACTIVE if v.armed else M.MAV_STATE_STANDBY
    return enc.heartbeat_encode(M.MAV_TYPE_QUADROTOR, v.ap.mav_autopilot, base,
                                v.ap.custom_mode(v.mode), status)


def gps_raw(v: VehicleState, enc: mavlink.MAVLink, now_s: float) -> Any:
    """GPS_RAW_INT: no fix before the estimate, then a 3D fix with the reported position."""
    t_us = int((now_s - v.boot_s) * 1e6)
    if v.readiness is Readiness.NO_ESTIMATE:
        return enc.gps_raw_int_encode(t_us, M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535,
                                      65535, 65535, 0)
    la, lo, al = reported(v, now_s)
    vel = v.flight.vel
    speed = math.hypot(vel[0], vel[1])
    cog = round(math.degrees(math.atan2(vel[0], vel[1])) * 100.0) % 36000
    return enc.gps_raw_int_encode(t_us, M.GPS_FIX_TYPE_3D_FIX, round(la * 1e7), round(lo * 1e7),
                                  round(al * 1000.0), GPS_EPH_CM, GPS_EPV_CM,
                                  int(speed * 100.0), cog, GPS_SATS)


def home_position(v: VehicleState, enc: mavlink.MAVLink) -> Any:
    """HOME_POSITION: home lat/lon/alt AMSL, and its offset from the EKF origin."""
    home = v.home_enu
    assert home is not None
    lat, lon, alt = v.world.frame.to_geodetic(home)
    origin = v.ekf_origin_enu if v.ekf_origin_enu is not None else home
    d = home - origin
    return enc.home_position_encode(
        round(float(lat) * 1e7), round(float(lon) * 1e7), round(float(alt) * 1000.0),
        float(d[1]), float(d[0]), float(-d[2]), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)


def autopilot_version(v: VehicleState, enc: mavlink.MAVLink) -> Any:
    """AUTOPILOT_VERSION: the capabilities a companion checks, the personality's version."""
    caps = (
        M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    )
    return enc.autopilot_version_encode(caps, v.ap.version_word, 0, 0, 0, b"\0" * 8, b"\0" * 8,
                                        b"\0" * 8, 0, 0, v.system_id)
