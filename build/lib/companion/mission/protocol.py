"""Sans-IO download of a mission, fence or rally list over the MAVLink mission protocol.

Events from ``companion.mavlink`` go in with the time they arrived; requests (our own
dataclasses, encoded by the link layer) come out; a timeout is judged on the time passed to
``poll``. No sockets, no clock. mavlink-facts.md, "Mission protocol": MISSION_REQUEST_LIST ->
MISSION_COUNT -> for each seq MISSION_REQUEST_INT -> MISSION_ITEM_INT -> MISSION_ACK.
"""

from __future__ import annotations

import enum
from collections import Counter
from dataclasses import dataclass

from companion import mavlink as mc

REQUEST_TIMEOUT_S = 1.5  # what ground stations wait for each answer before asking again
MAX_TRIES = 5  # requests of one answer before the download fails
MAX_RESTARTS = 3  # a plan that keeps changing under the download: give up after this many
MISSION_ACCEPTED = 0  # MAV_MISSION_ACCEPTED
MISSION_OPERATION_CANCELLED = 15  # MAV_MISSION_OPERATION_CANCELLED: we gave up


class MissionType(enum.IntEnum):
    """MAV_MISSION_TYPE."""

    MISSION = 0
    FENCE = 1
    RALLY = 2


class DownloadState(enum.Enum):
    """Where one download is."""

    IDLE = "idle"
    LISTING = "listing"  # MISSION_REQUEST_LIST sent, waiting for MISSION_COUNT
    ITEMS = "items"  # MISSION_REQUEST_INT for the next seq sent, waiting for its item
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class RequestList:
    """Send MISSION_REQUEST_LIST."""

    mission_type: int


@dataclass(frozen=True)
class RequestItem:
    """Send MISSION_REQUEST_INT for ``seq``."""

    seq: int
    mission_type: int


@dataclass(frozen=True)
class SendAck:
    """Send MISSION_ACK with ``result``."""

    result: int
    mission_type: int


Request = RequestList | RequestItem | SendAck

# MAV_MISSION_RESULT names, for the one line that reports a refusal.
RESULT_NAMES = {
    1: "ERROR", 2: "UNSUPPORTED_FRAME", 3: "UNSUPPORTED", 4: "NO_SPACE", 5: "INVALID",
    6: "INVALID_PARAM1", 13: "INVALID_SEQUENCE", 14: "DENIED", 15: "OPERATION_CANCELLED",
}


class MissionDownload:
    """One download of ``mission_type`` from system ``sysid`` (component ``compid``).

    ``start``, ``receive`` and ``poll`` return the requests to send; once ``state`` is DONE,
    ``items`` holds the items in seq order; once FAILED, ``reason`` says why in one line.
    Frames that are not for this download (another system, another type, somebody else's
    transfer, an item not asked for) are counted in ``ignored`` by reason and change nothing.
    """

    def __init__(self, sysid: int, compid: int, mission_type: int, *,
                 timeout_s: float = REQUEST_TIMEOUT_S, max_tries: int = MAX_TRIES,
                 our_sysid: int = mc.DAEMON_SYSTEM_ID) -> None:
        self.sysid = sysid
        self.compid = compid
        self.mission_type = int(mission_type)
        self.timeout_s = timeout_s
        self.max_tries = max_tries
        self.our_sysid = our_sysid
        self.state = DownloadState.IDLE
        self.count = 0
        self.items: list[mc.MissionItem] = []
        self.reason = ""
        self.restarts = 0
        self.requests_sent = 0
        self.ignored: Counter[str] = Counter()
        self._tries = 0
        self._sent_at = 0.0

    @property
    def busy(self) -> bool:
        """True while the download waits for an answer."""
        return self.state in (DownloadState.LISTING, DownloadState.ITEMS)

    # The one place the state changes.

    def _to(self, state: DownloadState, now: float) -> list[Request]:
        self.state = state
        self._tries = 0
        if state is DownloadState.LISTING:
            self.count = 0
            self.items = []
            return self._send(now)
        if state is DownloadState.ITEMS:
            return self._send(now)
        return []

    def _send(self, now: float) -> list[Request]:
        self._tries += 1
        self._sent_at = now
        self.requests_sent += 1
        if self.state is DownloadState.LISTING:
            return [RequestList(self.mission_type)]
        return [RequestItem(len(self.items), self.mission_type)]

    def _fail(self, why: str, now: float) -> list[Request]:
        self.reason = why
        self._to(DownloadState.FAILED, now)
        return [SendAck(MISSION_OPERATION_CANCELLED, self.mission_type)]

    # Inputs

    def start(self, now: float) -> list[Request]:
        """Begin (or begin again): ask for the list."""
        self.reason = ""
        self.restarts = 0
        return self._to(DownloadState.LISTING, now)

    def receive(self, ev: mc.Event, now: float) -> list[Request]:
        """One event from the link (any kind: those not for this download are ignored)."""
        if not isinstance(ev, mc.MissionCount | mc.MissionItem | mc.MissionAck):
            return []
        if ev.sysid != self.sysid or ev.compid != self.compid:
            self.ignored["other_system"] += 1
            return []
        if ev.target_system not in (0, self.our_sysid):
            self.ignored["other_client"] += 1  # a ground station's transfer on the same link
            return []
        if ev.mission_type != self.mission_type:
            self.ignored["other_type"] += 1
            return []
        if not self.busy:
            self.ignored["not_downloading"] += 1
            return []
        if isinstance(ev, mc.MissionAck):
            # A refusal (e.g. the plan is being uploaded by someone else): fail, say why.
            name = RESULT_NAMES.get(ev.result, str(ev.result))
            self.reason = f"refused by the autopilot: MAV_MISSION_{name}"
            self._to(DownloadState.FAILED, now)
            return []
        if isinstance(ev, mc.MissionCount):
            return self._on_count(ev.count, now)
        return self._on_item(ev, now)

    def _on_count(self, count: int, now: float) -> list[Request]:
        if self.state is DownloadState.ITEMS:
            if count == self.count:
                self.ignored["duplicate_count"] += 1
                return []
            return self.changed(now)  # the plan changed under us: a new count
        self.count = count
        if count == 0:
            self._to(DownloadState.DONE, now)
            return [SendAck(MISSION_ACCEPTED, self.mission_type)]
        return self._to(DownloadState.ITEMS, now)

    def _on_item(self, ev: mc.MissionItem, now: float) -> list[Request]:
        if self.state is not DownloadState.ITEMS or ev.seq != len(self.items):
            self.ignored["unrequested_item"] += 1  # a duplicate, or an answer we gave up on
            return []
        self.items.append(ev)
        if len(self.items) == self.count:
            self._to(DownloadState.DONE, now)
            return [SendAck(MISSION_ACCEPTED, self.mission_type)]
        return self._to(DownloadState.ITEMS, now)

    def take(self, now: float) -> list[mc.MissionItem]:
        """Back to IDLE once DONE or FAILED; the items downloaded (none after a failure)."""
        items = self.items if self.state is DownloadState.DONE else []
        self._to(DownloadState.IDLE, now)
        self.items = []
        return items

    def changed(self, now: float) -> list[Request]:
        """The plan changed during the download (MISSION_CURRENT total, a new count): restart."""
        if not self.busy:
            return []
        self.restarts += 1
        if self.restarts > MAX_RESTARTS:
            return self._fail(f"the plan changed {self.restarts} times during the download", now)
        return self._to(DownloadState.LISTING, now)

    def poll(self, now: float) -> list[Request]:
        """Ask again when an answer is overdue; fail after ``max_tries`` requests."""
        if not self.busy or now - self._sent_at < self.timeout_s:
            return []
        if self._tries >= self.max_tries:
            what = "MISSION_COUNT" if self.state is DownloadState.LISTING \
                else f"item {len(self.items)}"
            return self._fail(f"no {what} after {self._tries} requests", now)
        return self._send(now)
