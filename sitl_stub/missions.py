"""The vehicle side of the MAVLink mission protocol: missions, fences and rally points.

Uploads (MISSION_COUNT -> the vehicle asks for each item -> MISSION_ACK), downloads
(MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT or MISSION_REQUEST (40) ->
MISSION_ITEM_INT), MISSION_CLEAR_ALL, and MISSION_CURRENT's total. The personality picks the
request an upload uses (ArduCopter MISSION_REQUEST, as measured; PX4 MISSION_REQUEST_INT).
Plans survive a reboot, as the autopilots keep them in storage.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_stub.autopilot import Peer, VehicleState

M = mavlink

UPLOAD_TIMEOUT_S = 1.5  # an item asked for and not received: asked again after this long
UPLOAD_TRIES = 5  # then the upload is cancelled (MISSION_ACK OPERATION_CANCELLED)
MAX_ITEMS = 700  # ArduCopter's default storage holds about this many; more: NO_SPACE
MISSION_TYPES = (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY)
FENCE_COMMANDS = frozenset(range(5000, 5005))
RALLY_COMMANDS = frozenset({5100})
MISSION_FRAMES = frozenset({0, 2, 3, 5, 6, 10, 11})  # global and mission frames


@dataclass(frozen=True)
class Item:
    """One stored item, as MISSION_ITEM_INT carries it (x, y degE7)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float


class UploadState(enum.Enum):
    """Where an upload is."""

    IDLE = "idle"
    RECEIVING = "receiving"


@dataclass
class Upload:
    """One upload in progress (one at a time per plan type, as the autopilots do)."""

    peer: Any
    client: tuple[int, int]
    mission_type: int
    count: int
    items: list[Item] = field(default_factory=list)
    asked_at: float = 0.0
    tries: int = 0


class MissionStore:
    """A vehicle's plans by type and the uploads into them."""

    def __init__(self, v: VehicleState) -> None:
        self.v = v
        self.plans: dict[int, list[Item]] = {t: [] for t in MISSION_TYPES}
        self.uploads: dict[int, Upload] = {}
        self.current = 0
        self.changes = 0  # plans accepted (tests)

    # --- dispatch ----------------------------------------------------------------------

    def handle(self, msg: Any, peer: Peer, now_s: float) -> bool:
        """One mission-protocol message; False if ``msg`` is not one."""
        mid = msg.get_msgId()
        mtype = getattr(msg, "mission_type", 0)
        client = (msg.get_srcSystem(), msg.get_srcComponent())
        if mid not in (M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, M.MAVLINK_MSG_ID_MISSION_COUNT,
                       M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
                       M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
                       M.MAVLINK_MSG_ID_MISSION_ITEM, M.MAVLINK_MSG_ID_MISSION_ACK,
                       M.MAVLINK_MSG_ID_MISSION_SET_CURRENT):
            return False
        if mid == M.MAVLINK_MSG_ID_MISSION_SET_CURRENT:
            if 0 <= msg.seq < max(1, len(self.plans[0])):
                self.current = msg.seq
            return True
        if mtype not in MISSION_TYPES:
            self._ack(peer, client, M.MAV_MISSION_UNSUPPORTED, mtype)
            return True
        if mid == M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST:
            self.v.send(peer, peer.mav.mission_count_encode(
                client[0], client[1], len(self.plans[mtype]), mtype))
        elif mid in (M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_REQUEST):
            self._send_item(peer, client, msg.seq, mtype)
        elif mid == M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL:
            self.uploads.pop(mtype, None)
            self._commit(mtype, [])
            self._ack(peer, client, M.MAV_MISSION_ACCEPTED, mtype)
        elif mid == M.MAVLINK_MSG_ID_MISSION_COUNT:
            self._begin(peer, client, msg.count, mtype, now_s)
        elif mid in (M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM):
            self._on_item(peer, client, msg, mtype, now_s)
        # MISSION_ACK from a client ends its download: nothing to keep.
        return True

    # --- downloads (the vehicle sends) -------------------------------------------------

    def _send_item(self, peer: Peer, client: tuple[int, int], seq: int, mtype: int) -> None:
        plan = self.plans[mtype]
        if not 0 <= seq < len(plan):
            self._ack(peer, client, M.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = plan[seq]
        if seq == 0 and mtype == M.MAV_MISSION_TYPE_MISSION and self.v.ap.mission_home_item:
            it = self._home_item(it)
        self.v.send(peer, peer.mav.mission_item_int_encode(
            client[0], client[1], it.seq, it.frame, it.command,
            1 if mtype == 0 and seq == self.current else 0, it.autocontinue,
            *it.params, it.x, it.y, it.z, mtype))

    def _home_item(self, stored: Item) -> Item:
        """ArduPilot's item 0 as downloaded: the vehicle's home (AMSL, MAV_FRAME_GLOBAL), not
        what was uploaded there (measured); the stored item until home exists."""
        home = self.v.home_enu
        if home is None:
            return stored
        lat, lon, alt = (float(x) for x in self.v.world.frame.to_geodetic(home))
        return Item(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, (0.0, 0.0, 0.0, 0.0),
                    round(lat * 1e7), round(lon * 1e7), alt)

    # --- uploads (the vehicle asks) ----------------------------------------------------

    def _begin(self, peer: Peer, client: tuple[int, int], count: int, mtype: int,
               now_s: float) -> None:
        if count > MAX_ITEMS:
            self._ack(peer, client, M.MAV_MISSION_NO_SPACE, mtype)
            return
        if count == 0:
            self.uploads.pop(mtype, None)
            self._commit(mtype, [])
            self._ack(peer, client, M.MAV_MISSION_ACCEPTED, mtype)
            return
        up = self.uploads.get(mtype)
        if up is not None and up.client != client:
            self._ack(peer, client, M.MAV_MISSION_DENIED, mtype)  # someone else is uploading
            return
        self.uploads[mtype] = Upload(peer.key, client, mtype, count)
        self._ask(peer, self.uploads[mtype], now_s)

    def _ask(self, peer: Peer, up: Upload, now_s: float) -> None:
        up.asked_at = now_s
        up.tries += 1
        seq = len(up.items)
        if self.v.ap.mission_request_id == M.MAVLINK_MSG_ID_MISSION_REQUEST:
            msg = peer.mav.mission_request_encode(up.client[0], up.client[1], seq, up.mission_type)
        else:
            msg = peer.mav.mission_request_int_encode(up.client[0], up.client[1], seq,
                                                      up.mission_type)
        self.v.send(peer, msg)

    def _on_item(self, peer: Peer, client: tuple[int, int], msg: Any, mtype: int,
                 now_s: float) -> None:
        up = self.uploads.get(mtype)
        if up is None or up.client != client:
            return  # not uploading: ArduPilot ignores stray items
        if msg.seq != len(up.items):
            self._ask(peer, up, now_s)  # out of order: ask for the one we need
            return
        if msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM_INT:
            x, y = int(msg.x), int(msg.y)
        else:  # MISSION_ITEM: degrees as floats
            if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
                self._refuse(peer, up, M.MAV_MISSION_INVALID_PARAM5_X)
                return
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        why = self._item_problem(mtype, msg.command, msg.frame, msg.z)
        if why:
            self._refuse(peer, up, why)
            return
        up.items.append(Item(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                             params, x, y, float(msg.z)))
        up.tries = 0
        if len(up.items) < up.count:
            self._ask(peer, up, now_s)
            return
        del self.uploads[mtype]
        self._commit(mtype, up.items)
        self._ack(peer, client, M.MAV_MISSION_ACCEPTED, mtype)

    def _item_problem(self, mtype: int, command: int, frame: int, z: float) -> int:
        if not math.isfinite(z):
            return int(M.MAV_MISSION_INVALID_PARAM7)
        if mtype == M.MAV_MISSION_TYPE_FENCE and command not in FENCE_COMMANDS:
            return int(M.MAV_MISSION_UNSUPPORTED)
        if mtype == M.MAV_MISSION_TYPE_RALLY and command not in RALLY_COMMANDS:
            return int(M.MAV_MISSION_UNSUPPORTED)
        if frame not in MISSION_FRAMES:
            return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
        return 0

    def _refuse(self, peer: Peer, up: Upload, result: int) -> None:
        del self.uploads[up.mission_type]
        self._ack(peer, up.client, result, up.mission_type)

    def _commit(self, mtype: int, items: list[Item]) -> None:
        self.plans[mtype] = list(items)
        self.changes += 1
        if mtype == M.MAV_MISSION_TYPE_MISSION:
            self.current = 0

    def _ack(self, peer: Peer, client: tuple[int, int], result: int, mtype: int) -> None:
        self.v.send(peer, peer.mav.mission_ack_encode(client[0], client[1], result, mtype))

    # --- timers and telemetry ----------------------------------------------------------

    def tick(self, now_s: float) -> None:
        """Ask again for an overdue item; cancel an upload that stopped answering."""
        for up in list(self.uploads.values()):
            if now_s - up.asked_at < UPLOAD_TIMEOUT_S:
                continue
            peer = self.v.peers.get(up.peer)
            if peer is None or up.tries >= UPLOAD_TRIES:
                del self.uploads[up.mission_type]
                if peer is not None:
                    self._ack(peer, up.client, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
                continue
            self._ask(peer, up, now_s)

    def mission_current(self, enc: mavlink.MAVLink) -> Any:
        """MISSION_CURRENT: the current item and the mission's length (home left out on ArduPilot)."""
        n = len(self.plans[0])
        if self.v.ap.mission_home_item and n > 0:
            n -= 1
        if n == 0:
            n = self.v.ap.mission_empty_total
        return enc.mission_current_encode(self.current, n, 0, 0)
