"""Upload a mission or a fence to a real autopilot with pymavlink, as a ground station does.

The upload protocol (MISSION_COUNT, the autopilot asks each item with MISSION_REQUEST or
MISSION_REQUEST_INT, MISSION_ITEM_INT answers, MISSION_ACK ends it), retried as ground
stations do. Used before the daemon connects, so that it finds the plan on the autopilot.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil

UPLOAD_TIMEOUT_S = 30.0
HEARTBEAT_TIMEOUT_S = 60.0
COUNT_RETRY_S = 2.0
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION = 5002


@dataclass(frozen=True)
class Item:
    """One MISSION_ITEM_INT: command, frame, params 1-4, lat/lon degrees, z (frame's unit)."""

    command: int
    lat_deg: float
    lon_deg: float
    z: float = 0.0
    frame: int = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


def connect(url: str, source_system: int = 245) -> Any:
    """A pymavlink connection that has heard the autopilot's heartbeat."""
    conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=190)
    wait_heartbeat(conn, url)
    return conn


def wait_heartbeat(conn: Any, url: str = "") -> None:
    """Heartbeats out (so a UDP autopilot link learns where we are) until the autopilot's."""
    deadline = time.monotonic() + HEARTBEAT_TIMEOUT_S
    while time.monotonic() < deadline:
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                0, 0, 0)
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if m is not None and m.get_srcComponent() == 1:
            return
    raise RuntimeError(f"no autopilot heartbeat on {url or conn}")


def upload(conn: Any, sysid: int, items: list[Item], mission_type: int = 0) -> list[str]:
    """Upload ``items`` (seq 0 first); the request message types the autopilot used, in order.

    RuntimeError with the autopilot's MISSION_ACK result when it refuses the plan.
    """
    asked: list[str] = []
    deadline = time.monotonic() + UPLOAD_TIMEOUT_S
    next_count = 0.0
    started = False
    while time.monotonic() < deadline:
        if not started and time.monotonic() >= next_count:
            # Component 1: ArduPilot refuses an upload addressed to component 0 (result 4).
            conn.mav.mission_count_send(sysid, 1, len(items), mission_type)
            next_count = time.monotonic() + COUNT_RETRY_S
        m = conn.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                            blocking=True, timeout=0.5)
        if m is None or m.get_srcSystem() != sysid:
            continue
        if getattr(m, "mission_type", 0) != mission_type:
            continue
        if m.get_type() == "MISSION_ACK":
            if not started and m.type != 0:
                continue  # an answer to an earlier COUNT: the retry will tell
            if m.type != 0:
                raise RuntimeError(f"upload of {len(items)} items (type {mission_type}) refused: "
                                   f"MISSION_ACK {m.type}")
            return asked
        started = True
        asked.append(m.get_type())
        it = items[m.seq]
        conn.mav.mission_item_int_send(sysid, 1, m.seq, it.frame, it.command, 0, 1, *it.params,
                                       round(it.lat_deg * 1e7), round(it.lon_deg * 1e7), it.z,
                                       mission_type)
    raise RuntimeError(f"upload of {len(items)} items (type {mission_type}) not finished in "
                       f"{UPLOAD_TIMEOUT_S} s")


def param_set(conn: Any, sysid: int, name: str, value: float, timeout_s: float = 10.0) -> None:
    """PARAM_SET until the autopilot's PARAM_VALUE echoes ``value``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        conn.mav.param_set_send(sysid, 1, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
        if m is not None and m.param_id == name and abs(m.param_value - value) < 1e-3:
            return
    raise RuntimeError(f"{name} = {value:g} not confirmed by the autopilot in {timeout_s} s")


SIGNING_EPOCH_S = 1_420_070_400  # 2015-01-01 00:00:00 UTC: MAVLink 2 signing timestamps count from it


def setup_signing(conn: Any, sysid: int, key: bytes) -> None:
    """SETUP_SIGNING: give the autopilot ``key`` (32 bytes) and the current signing timestamp."""
    stamp = int((time.time() - SIGNING_EPOCH_S) * 100_000)  # 10 us units
    for _ in range(3):  # no answer is defined: sent a few times, as MAVProxy's `signing setup`
        conn.mav.setup_signing_send(sysid, 1, list(key), stamp)
        time.sleep(0.2)
