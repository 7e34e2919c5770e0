"""One simulated autopilot, sans-IO: MAVLink bytes in, MAVLink bytes out, time passed in.

A ``Vehicle`` owns the protocol of one system id (component 1): readiness, arming, modes,
command dispatch, parameters, telemetry streams per peer, signing and faults. What differs
between autopilots is its personality (``ap``: ``sitl_stub.ardupilot.ArduCopter`` or
``sitl_stub.px4.Px4``); its body is ``flight`` (``sitl_stub.flight.Flight``) in a shared
``World``. Peers are opaque hashable keys chosen by the I/O layer (one per link or TCP
connection); each has its own codec (sequence numbers, partial frames, signing link id) and
its own stream intervals, as MAVLink's per-channel SET_MESSAGE_INTERVAL requires.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc
from companion.config import FaultConfig, StubConfig
from sitl_stub import telemetry
from sitl_stub.ardupilot import ArduCopter
from sitl_stub.autopilot import (
    NEEDS_POSITION,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_FAILED,
    RESULT_UNSUPPORTED,
    Autopilot,
    Command,
    FlightMode,
    Peer,
    PeerKey,
    Personality,
    Readiness,
)
from sitl_stub.faults import DelayLine, GpsFaults, fault_rng
from sitl_stub.flight import Event, Flight, Guidance
from sitl_stub.missions import MissionStore
from sitl_stub.px4 import Px4, px4_custom_mode
from sitl_stub.receive import HANDLED_TARGET_OFFSET, Receiver
from sitl_stub.wire import FrameEncoder
from sitl_stub.world import World

__all__ = [
    "HANDLED_TARGET_OFFSET", "RESULT_ACCEPTED", "RESULT_DENIED", "RESULT_FAILED",
    "RESULT_UNSUPPORTED", "FlightMode", "Guidance", "Peer", "PeerKey", "Personality",
    "Readiness", "Vehicle", "load_signing_key", "px4_custom_mode",
]

M = mavlink

REBOOT_DOWNTIME_S = 1.0  # silent, deaf, after a reboot
SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01 00:00 UTC
SIGNING_TICKS_PER_S = 100_000  # 10 us units
ADSB_LIST_PERIOD_S = 1.0  # AP_ADSB: a new pass over the aircraft list at most this often
MAX_PER_TICK = 8  # at most this many of one message per peer per tick (then skip ahead)
FORCE_DISARM_MAGIC = 21196.0  # COMPONENT_ARM_DISARM param2: disarm even in flight
# Leading params a command turns into ints or intervals (they must be finite).
INT_PARAMS: dict[int, int] = {
    M.MAV_CMD_SET_MESSAGE_INTERVAL: 2, M.MAV_CMD_REQUEST_MESSAGE: 1, M.MAV_CMD_DO_SET_MODE: 3,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: 1,
}
PERSONALITIES: dict[Personality, type[Autopilot]] = {
    Personality.ARDUPILOT: ArduCopter, Personality.PX4: Px4,
}


def load_signing_key(text_or_bytes: bytes) -> bytes:
    """A signing key file's content: 32 raw bytes or 64 hex characters (whitespace ignored)."""
    if len(text_or_bytes) == 32:
        return bytes(text_or_bytes)
    s = text_or_bytes.strip()
    if len(s) == 64:
        try:
            return bytes.fromhex(s.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ValueError("a signing key is 32 raw bytes or 64 hex characters")


class Vehicle:
    """A MAVLink 2 autopilot (component 1) with ArduCopter or PX4 behaviour; see module doc."""

    def __init__(
        self,
        system_id: int,
        world: World,
        index: int,
        stub: StubConfig,
        faults: FaultConfig | None = None,
        *,
        start_s: float = 0.0,
        personality: Personality | None = None,
        signing_key: bytes | None = None,
        wall_clock_offset_s: float = 0.0,
    ) -> None:
        self.system_id = system_id
        self.world = world
        self.index = index
        self.cfg = stub
        self.faults = f = faults or FaultConfig()
        self.personality = personality or Personality(stub.autopilot)
        self.ap: Autopilot = PERSONALITIES[self.personality](stub)
        self.signing_key = signing_key
        self.wall_clock_offset_s = wall_clock_offset_s
        self.start_s = start_s
        self.peers: dict[PeerKey, Peer] = {}
        self._outbox: list[tuple[PeerKey, bytes]] = []
        self._in = DelayLine(f, f.loss_in_pct, fault_rng(f.seed, system_id, 0))
        self._out = DelayLine(f, f.loss_out_pct, fault_rng(f.seed, system_id, 1))
        self.gps = GpsFaults(f, fault_rng(f.seed, system_id, 2))
        self.rx = Receiver(self)
        self.counters = self.rx.counters
        self.flight = Flight(world, index)
        self.missions = MissionStore(self)  # kept across reboots, as in the autopilot's storage
        self._rebooted_by_fault = False
        self._next_link_id = 0
        self.reboots = 0
        self.statustexts: list[str] = []  # every STATUSTEXT sent (tests, logs)
        # What its ADS-B receiver hears (ADSB_VEHICLE fields per aircraft), for the peers that
        # asked (personality ``adsb_on_request``).
        self.traffic: list[tuple[int | bytes, ...]] = []
        self._last_tick_s = start_s
        self._down_until = -math.inf
        self._boot(start_s)

    # ------------------------------------------------------------------ state (one place)

    def _boot(self, now_s: float) -> None:
        """Fresh autopilot state: disarmed, boot mode, readiness re-run."""
        self.boot_s = now_s
        self.readiness = Readiness.NO_ESTIMATE
        self.mode = self.ap.boot_mode
        self.home_enu: np.ndarray | None = None
        self.ekf_origin_enu: np.ndarray | None = None
        self.last_setpoint_s = -math.inf
        self.stream_start_s = -math.inf  # when the current setpoint stream began
        self._last_tick_s = now_s
        self.params = self.ap.default_params(self.system_id)
        self.ap.reset()
        self.flight.reset(now_s)
        self.flight.set_home(None)

    def _set_readiness(self, now_s: float) -> None:
        age = now_s - self.boot_s
        if self.readiness is Readiness.NO_ESTIMATE and age >= self.cfg.position_estimate_s:
            # The EKF origin (and home, until arming moves it) is where the estimate began.
            self.readiness = Readiness.ESTIMATE
            here = self.flight.pos.copy()
            self.ekf_origin_enu = here
            self._set_home(here.copy())
        if self.readiness is Readiness.ESTIMATE and age >= self.ap.takeoff_ready_s:
            self.readiness = Readiness.READY

    def _set_home(self, home: np.ndarray) -> None:
        self.home_enu = home
        self.flight.set_home(home)

    def set_mode(self, mode: FlightMode, now_s: float) -> None:
        """Enter ``mode``: the flight controller picks the guidance it implies."""
        self.mode = mode
        self.flight.enter(mode, self.home_enu, self.ap.rtl_alt_m(self.params))

    def arm(self, now_s: float) -> None:
        """Arm where it stands: home moves here."""
        self.flight.arm(now_s)
        self._set_home(self.flight.pos.copy())
        self.set_mode(self.mode, now_s)

    def disarm(self, reason: str) -> None:
        """Disarm, telling every peer why."""
        self.flight.disarm()
        self.statustext(reason, M.MAV_SEVERITY_INFO)

    # ------------------------------------------------------------------ I/O surface

    def add_peer(self, key: PeerKey) -> Peer:
        """Start talking to ``key`` (a link whose far end is known); idempotent."""
        peer = self.peers.get(key)
        if peer is not None:
            return peer
        mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=1)
        mav.robust_parsing = True  # bad bytes become BAD_DATA messages instead of exceptions
        if self.signing_key is not None:
            mav.signing.secret_key = self.signing_key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = self._next_link_id & 0xFF
            mav.signing.timestamp = self._signing_now(self._last_tick_s)
            self._next_link_id += 1
        enc = FrameEncoder(mav, self.system_id, 1, self.ap.truncate_payloads)
        peer = Peer(key=key, mav=mav, enc=enc, intervals=self.ap.stream_defaults())
        if self.signing_key is not None:
            peer.splitter = mc.FrameSplitter(mc.KNOWN_IDS)
        peer.next_due = self._last_tick_s
        self.peers[key] = peer
        return peer

    def remove_peer(self, key: PeerKey) -> None:
        """Forget ``key`` (TCP connection closed)."""
        self.peers.pop(key, None)

    def receive_bytes(self, data: bytes, now_s: float, peer: PeerKey) -> None:
        """Feed bytes that arrived from ``peer`` at ``now_s`` (whole datagrams or stream chunks)."""
        if self._in.active:
            self._in.push(now_s, now_s - self.start_s, peer, data)
            for key, d in self._in.pop_due(now_s):
                self._process(d, now_s, key)
        else:
            self._process(data, now_s, peer)

    def _process(self, data: bytes, now_s: float, key: PeerKey) -> None:
        if now_s < self._down_until:
            return
        self.rx.process(self.peers.get(key) or self.add_peer(key), data, now_s)

    def outgoing(self) -> list[tuple[PeerKey, bytes]]:
        """Take the packets ready to send, each with the peer it is for."""
        out, self._outbox = self._outbox, []
        return out

    def tick(self, now_s: float) -> None:
        """Run timers, mode logic and telemetry up to ``now_s`` (after the world stepped)."""
        dt = max(0.0, now_s - self._last_tick_s)
        self._last_tick_s = now_s
        if self._in.active:
            for key, d in self._in.pop_due(now_s):
                self._process(d, now_s, key)
        f = self.faults
        if not self._rebooted_by_fault and f.reboot_at_s >= 0.0 \
                and now_s - self.start_s >= f.reboot_at_s:
            self._rebooted_by_fault = True
            self.reboot(now_s)
        if now_s < self._down_until:
            return
        if self.readiness is not Readiness.READY:
            self._set_readiness(now_s)
        ev = self.flight.update(now_s, self.ap.disarm_delay_s(self.params))
        if ev is Event.LANDED:
            self.disarm("Disarming motors: landed")
        elif ev is Event.AUTO_DISARM:
            self.disarm("Disarming motors: auto disarm")
        elif ev is Event.TAKEOFF_DONE:
            self.ap.on_takeoff_done(self, now_s)
        self.ap.tick(self, now_s)
        if self.missions.uploads:
            self.missions.tick(now_s)
        self.flight.update_yaw(dt)
        for peer in self.peers.values():
            if now_s >= peer.next_due:
                self._send_streams(peer, now_s)
        if self._out.active:
            self._outbox.extend(self._out.pop_due(now_s))

    def reboot(self, now_s: float) -> None:
        """Power-cycle: on the ground where it is, fresh state, silent for REBOOT_DOWNTIME_S."""
        self.reboots += 1
        p = self.flight.pos.copy()
        p[2] = self.world.ground[self.index]
        self.world.teleport(self.index, p)
        self._in.clear()
        self._out.clear()
        self._boot(now_s + REBOOT_DOWNTIME_S)
        self._down_until = now_s + REBOOT_DOWNTIME_S
        self._last_tick_s = now_s
        for peer in self.peers.values():
            peer.intervals = self.ap.stream_defaults()
            peer.due.clear()
            peer.next_due = self._down_until

    # ------------------------------------------------------------------ derived state

    @property
    def armed(self) -> bool:
        """Motors armed."""
        return self.flight.armed

    @property
    def yaw(self) -> float:
        """Heading, rad clockwise from north."""
        return self.flight.yaw

    @property
    def mode_name(self) -> str:
        """The mode as the personality names it (GUIDED, OFFBOARD, HOLD, ...)."""
        return self.ap.mode_name(self.mode)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode in the personality's encoding."""
        return self.ap.custom_mode(self.mode)

    def height_m(self) -> float:
        """Height above this vehicle's ground."""
        return self.flight.height_m()

    def relative_alt_m(self) -> float:
        """Height above home (above the ground before home exists)."""
        z = float(self.flight.pos[2])
        home = self.home_enu
        return z - float(home[2]) if home is not None else z - float(self.world.ground[self.index])

    def home_amsl_m(self) -> float:
        """Home's altitude above mean sea level (the ground's before home exists)."""
        home = self.home_enu if self.home_enu is not None else self.flight.pos.copy()
        return float(self.world.frame.to_geodetic(home)[2])

    # ------------------------------------------------------------------ commands

    def on_command(self, c: Command, now_s: float, peer: Peer) -> None:
        """Answer one COMMAND_LONG / COMMAND_INT with a COMMAND_ACK (and what it asked for)."""
        p, command = c.p, c.command
        after: list[int] = []
        if not all(math.isfinite(x) for x in p[: INT_PARAMS.get(command, 0)]):
            # Those params become ints, modes or intervals: NaN and inf would raise or stall
            # streams. Others may be NaN (MAVSDK sends NaN for unused params).
            self.ack(peer, c.msg, command, RESULT_DENIED)
            return
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.set_interval(peer, int(p[0]), p[1], now_s)
        elif command == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            ok = mid in self.ap.streamable() or mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            result = RESULT_ACCEPTED if ok else RESULT_DENIED
            if ok:
                after.append(mid)
        elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = RESULT_ACCEPTED
            after.append(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif command == M.MAV_CMD_GET_HOME_POSITION:
            result = RESULT_ACCEPTED if self.home_enu is not None else RESULT_FAILED
            if self.home_enu is not None:
                after.append(M.MAVLINK_MSG_ID_HOME_POSITION)
        elif command == M.MAV_CMD_DO_SET_MODE:
            result = RESULT_UNSUPPORTED if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED \
                else self.request_mode_word(self.ap.mode_word(p), now_s)
        elif command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._request_arm(p[0] >= 0.5, p[1] == FORCE_DISARM_MAGIC, now_s)
        elif command == M.MAV_CMD_NAV_TAKEOFF:
            result = self.ap.takeoff(self, c, now_s)
        elif command == M.MAV_CMD_NAV_LAND:
            result = self.request_mode(FlightMode.LAND, now_s)
        elif command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self.request_mode(FlightMode.RTL, now_s)
        elif command == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if int(p[0]) == 1 and not self.armed:
                self.ack(peer, c.msg, command, RESULT_ACCEPTED)
                self.reboot(now_s)
                return
            result = RESULT_DENIED if int(p[0]) == 1 else RESULT_UNSUPPORTED
        else:
            own = self.ap.command(self, peer, c, now_s)
            result = RESULT_UNSUPPORTED if own is None else own
        self.ack(peer, c.msg, command, result)
        for mid in after:
            self.send_now(peer, mid, now_s)

    def refuse(self, text: str) -> int:
        """Refuse with a STATUSTEXT and the personality's refusal result."""
        self.statustext(text, M.MAV_SEVERITY_CRITICAL)
        return self.ap.refusal

    def _request_arm(self, arm: bool, force: bool, now_s: float) -> int:
        if not arm:
            if not self.armed:
                return RESULT_ACCEPTED
            if self.flight.landed_state != M.MAV_LANDED_STATE_ON_GROUND and not force:
                return self.refuse("Disarm: vehicle is flying")
            self.disarm("Disarming motors")
            return RESULT_ACCEPTED
        if self.armed:
            return RESULT_ACCEPTED
        why = self.ap.arm_refusal(self)
        if why:
            return self.ap.refuse_arm(self, why)
        self.arm(now_s)
        self.statustext("Arming motors", M.MAV_SEVERITY_INFO)
        return RESULT_ACCEPTED

    def request_mode(self, mode: FlightMode, now_s: float) -> int:
        """Switch to ``mode`` if the personality allows it now."""
        if mode in NEEDS_POSITION and self.readiness is Readiness.NO_ESTIMATE:
            return self.refuse("Flight mode change failed")
        result = self.ap.can_enter(self, mode, now_s)
        if result == RESULT_ACCEPTED and mode is not self.mode:
            self.set_mode(mode, now_s)
        return result

    def request_mode_word(self, custom_mode: int, now_s: float) -> int:
        """SET_MODE / DO_SET_MODE with a custom_mode word in the personality's encoding."""
        mode = self.ap.decode_mode(custom_mode)
        if mode is None:
            return self.ap.unknown_mode(self, custom_mode)
        return self.request_mode(mode, now_s)

    def set_interval(self, peer: Peer, mid: int, interval_us: float, now_s: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL on this peer: -1 off, 0 default, else µs."""
        if mid not in self.ap.streamable():
            return RESULT_DENIED
        if interval_us < 0:
            peer.intervals[mid] = 0.0
        elif interval_us == 0:
            peer.intervals[mid] = self.ap.stream_defaults().get(mid, 0.0)
        else:
            peer.intervals[mid] = interval_us / 1e6
        peer.due[mid] = now_s
        peer.next_due = now_s
        return RESULT_ACCEPTED

    # ------------------------------------------------------------------ send path

    def _signing_now(self, now_s: float) -> int:
        wall = now_s + self.wall_clock_offset_s - SIGNING_EPOCH_UNIX_S
        return max(0, int(wall * SIGNING_TICKS_PER_S))

    def _push(self, peer: Peer, data: bytes) -> None:
        if self._out.active:
            self._out.push(self._last_tick_s, self._last_tick_s - self.start_s, peer.key, data)
            self._outbox.extend(self._out.pop_due(self._last_tick_s))
        else:
            self._outbox.append((peer.key, data))

    def _sync_signing(self, mav: mavlink.MAVLink) -> None:
        if self.signing_key is not None:
            mav.signing.timestamp = max(mav.signing.timestamp, self._signing_now(self._last_tick_s))

    def send(self, peer: Peer, msg: Any) -> None:
        """Pack a pymavlink message on ``peer``'s codec and queue it."""
        mav = peer.mav
        self._sync_signing(mav)
        data: bytes = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        self._push(peer, data)

    def send_now(self, peer: Peer, mid: int, now_s: float) -> None:
        """Send message ``mid`` once, as its stream would."""
        body = telemetry.payload(self, peer, mid, now_s)
        if body is None:
            return
        if isinstance(body, bytes):
            self._sync_signing(peer.mav)
            self._push(peer, peer.enc.frame(mid, body))
        else:
            self.send(peer, body)

    def ack(self, peer: Peer, msg: Any, command: int, result: int) -> None:
        """COMMAND_ACK to the sender of ``msg``."""
        self.send(peer, peer.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    # -- manned traffic (sitl_stub/traffic.py) ----------------------------------------------

    def forward_traffic(self, reports: list[tuple[int | bytes, ...]], now_s: float) -> None:
        """What the receiver heard now: kept for the peers that ask (``adsb_on_request``), else
        ADSB_VEHICLE to every peer for each report; nothing while rebooting."""
        if now_s < self._down_until:
            return
        if self.ap.adsb_on_request:
            self.traffic = reports
            return
        for peer in self.peers.values():
            for fields in reports:
                self.send(peer, peer.mav.adsb_vehicle_encode(*fields))

    def next_adsb(self, peer: Peer, now_s: float) -> Any:
        """ArduPilot's ADSB_VEHICLE stream: one aircraft per message; a new pass over the list
        at most once a second after the last began; None when there is nothing to send."""
        traffic = self.traffic
        if not traffic:
            return None
        if peer.adsb_index >= len(traffic):
            if now_s - peer.adsb_list_start_s < ADSB_LIST_PERIOD_S:
                return None
            peer.adsb_list_start_s = now_s
            peer.adsb_index = 0
        fields = traffic[peer.adsb_index]
        peer.adsb_index += 1
        return peer.mav.adsb_vehicle_encode(*fields)

    def statustext(self, text: str, severity: int) -> None:
        """STATUSTEXT to every peer."""
        self.statustexts.append(text)
        for peer in self.peers.values():
            self.send(peer, peer.mav.statustext_encode(severity, text.encode()[:50]))

    def _send_streams(self, peer: Peer, now_s: float) -> None:
        nxt = math.inf
        due_map = peer.due
        for mid, interval in peer.intervals.items():
            if interval <= 0.0:
                continue
            due = due_map.get(mid, now_s)
            if now_s >= due:
                # Faster than the physics tick (PX4 ATTITUDE 100 Hz): several per tick, each
                # stamped with its own due time; keep the phase unless far behind.
                sent = 0
                while now_s >= due and sent < MAX_PER_TICK:
                    self.send_now(peer, mid, due)
                    due += interval
                    sent += 1
                if now_s >= due:
                    due = now_s + interval
                due_map[mid] = due
            if due < nxt:
                nxt = due
        peer.next_due = nxt
