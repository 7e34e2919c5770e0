"""Pure tier: hostile input on an unsigned link changes nothing; the input budget is not starved.

Replayed frames (boot timeline, heartbeat confirmation), oversized
datagrams, a full PX4 onboard stream, PX4's take-off form and stream rates, and the brake
of a vehicle whose data goes stale. Literal values; no sockets.
"""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks import fuzzgen as fg
from companion import mavlink as mc
from companion.config import PlannerConfig, parse_config
from companion.daemon import DaemonCore
from companion.fleet import PX4_QUIET_IDS, Fleet, LinkState
from companion.planner import FleetInput, Obstacles, Planner
from companion.replay import (
    HB_CONFIRM_SILENT_S,
    REBOOT_CONFIRM_FIXES,
    BootTimeline,
    HeartbeatConfirm,
)
from companion.takeoff import takeoff_command
from companion.transport import MAX_INGRESS_DATAGRAM_BYTES, LinkCore
from tests.configs import header, udpin, vehicle

ADDR = ("127.0.0.1", 5000)
LAT_E7, LON_E7 = -353632610, 1491652300
GUIDED, STABILIZE, LAND = 4, 0, 9  # ArduCopter custom modes
ARMED, DISARMED = 129, 1


class Autopilot:
    """Frames one ArduCopter would send, its sequence number counting every frame."""

    def __init__(self, sysid: int = 1, autopilot: int = 3) -> None:
        self.sysid = sysid
        self.autopilot = autopilot
        self.seq = 0

    def _frame(self, msgid: int, payload: bytes) -> bytes:
        f = fg.frame_v2(msgid, payload, self.sysid, 1, self.seq)
        self.seq = (self.seq + 1) % 256
        return f

    def heartbeat(self, custom_mode: int = GUIDED, base_mode: int = ARMED) -> bytes:
        return self._frame(0, fg.heartbeat_payload(custom_mode, autopilot=self.autopilot,
                                                   base_mode=base_mode))

    def position(self, t_ms: int, north_cm: int = 0, up_mm: int = 20_000) -> bytes:
        # ~0.09 m a degE7 of latitude: north_cm / 1.11 degE7.
        return self._frame(33, fg.gpi_payload(t_ms, LAT_E7 + int(north_cm / 1.11), LON_E7,
                                              584_000 + up_mm, up_mm, 0, 0, 0, 65535))

    def attitude(self) -> bytes:
        return self._frame(30, bytes(28))


def one_vehicle(daemon: dict[str, Any] | None = None) -> tuple[Fleet, LinkCore]:
    cfg = parse_config(header(daemon=daemon) + vehicle(1, udpin(14550), goal=(100.0, 0.0, 20.0)))
    return Fleet(cfg), LinkCore("udpin:0.0.0.0:14550", mc.MavlinkPeer, 1)


def feed(fleet: Fleet, link: LinkCore, data: bytes, now: float) -> None:
    for ev in link.receive(data, ADDR, now):
        fleet.handle(ev, now)


# --- Boot timeline ----------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(60_000, 119_900), st.booleans()), min_size=1, max_size=200),
       st.floats(0.0, 30.0))
def test_replayed_positions_never_count_as_a_reboot(replays: list[tuple[int, bool]],
                                                    silence_s: float) -> None:
    """A minute of a live 10 Hz stream, then any of it replayed, after any silence, in any order."""
    b = BootTimeline()
    boot_ms = 60_000
    now = 100.0
    for k in range(600):  # one minute of the live stream, arriving at now - boot + t
        assert b.judge(boot_ms + 100 * k, now + 0.1 * k, now) == "take"
    now += 60.0
    for t_ms, gap in replays:
        now += silence_s if gap else 0.01
        # After a long silence a replay may look like a new boot starting, never a confirmed one.
        assert b.judge(t_ms, now, now) in ("old", "candidate")


def test_a_real_reboot_is_believed_after_its_fixes_and_a_heartbeat() -> None:
    b = BootTimeline()
    for k in range(100):
        assert b.judge(600_000 + 100 * k, 10.0 + 0.1 * k, 10.0) == "take"
    # Silent 3 s, then a new boot: boot time near zero, counting up with our clock.
    t0 = 22.9
    verdicts = [b.judge(1_500 + 100 * k, t0 + 0.1 * k, t0 + 0.05) for k in range(REBOOT_CONFIRM_FIXES)]
    assert verdicts == ["candidate"] * (REBOOT_CONFIRM_FIXES - 1) + ["reboot"]
    assert b.judge(1_500 + 100 * REBOOT_CONFIRM_FIXES, t0 + 0.5, t0) == "take"


def test_a_new_boot_without_a_heartbeat_or_interrupted_by_the_old_one_is_not_believed() -> None:
    b = BootTimeline()
    b.judge(600_000, 10.0, 10.0)
    for k in range(10):  # fixes of a new boot, but no heartbeat since it began
        assert b.judge(1_000 + 100 * k, 12.0 + 0.1 * k, 9.0) == "candidate"
    c = BootTimeline()
    c.judge(600_000, 10.0, 10.0)
    for k in range(10):  # the old boot keeps reporting in between: it never stopped
        assert c.judge(1_000 + 100 * k, 11.0 + 0.1 * k, 12.0) == "candidate"
        assert c.judge(600_100 + 100 * k, 11.05 + 0.1 * k, 12.0) == "take"


# --- Heartbeats -------------------------------------------------------------------------------


def test_a_change_of_state_needs_a_second_heartbeat_and_a_replay_between_real_ones_does_nothing() -> None:
    h = HeartbeatConfirm()
    assert h.see(GUIDED, True, 0.0)
    for k in range(1, 30):
        assert h.see(GUIDED, True, float(k))  # the real heartbeat, 1 Hz
        assert not h.see(STABILIZE, False, k + 0.1)  # replayed ones in between, each second
        assert not h.see(STABILIZE, False, k + 0.95)  # still contradicted by the next real one
    assert h.see(GUIDED, True, 30.0)
    assert h.state == (GUIDED, True)
    assert not h.see(STABILIZE, False, 31.0)  # a real change ...
    for k in range(1, 10):
        h.position(31_000 + 100 * k)  # positions at 10 Hz: the vehicle's clock goes on
    assert not h.see(STABILIZE, False, 32.0)
    for k in range(10, 20):
        h.position(31_000 + 100 * k)
    assert h.see(STABILIZE, False, 33.0)  # ... taken with the third heartbeat, 2 s later
    assert h.state == (STABILIZE, False)


def test_replays_across_a_stalled_stream_are_not_believed_until_the_vehicles_clock_goes_on() -> None:
    """The vehicle's stream stalls for 3 s (a loaded link): two replays 1.5 s apart in the gap
    confirm nothing, and the real heartbeat that ends the gap contradicts them."""
    h = HeartbeatConfirm()
    assert h.see(GUIDED, True, 0.0)
    h.position(10_000)
    assert not h.see(STABILIZE, False, 0.5)  # replay, then the stream stalls ...
    assert not h.see(STABILIZE, False, 2.1)  # ... and a replay 1.6 s later, no position between
    h.position(13_000)  # the stream comes back: one position, 3 s later on its clock ...
    assert not h.see(STABILIZE, False, 3.51)  # ... is no span, a replay right after it neither
    assert h.see(GUIDED, True, 3.52)  # the real heartbeat
    assert h.state == (GUIDED, True)
    # With no position stream at all, agreement for HB_CONFIRM_SILENT_S is what believes.
    assert not h.see(STABILIZE, False, 10.0)
    assert not h.see(STABILIZE, False, 10.0 + HB_CONFIRM_SILENT_S - 0.1)
    assert h.see(STABILIZE, False, 10.0 + HB_CONFIRM_SILENT_S)
    assert h.state == (STABILIZE, False)
    # A change after which the positions stop (one more, then none): believed after as long.
    assert not h.see(LAND, False, 30.0)
    h.position(40_000)
    assert not h.see(LAND, False, 32.0)  # 2 s on our clock, no span on the vehicle's
    assert not h.see(LAND, False, 30.0 + HB_CONFIRM_SILENT_S - 0.1)
    assert h.see(LAND, False, 30.0 + HB_CONFIRM_SILENT_S)


def test_a_change_asked_for_and_acknowledged_is_taken_at_once() -> None:
    h = HeartbeatConfirm()
    assert h.see(GUIDED, False, 0.0)
    h.expect(0.5, armed=True)  # COMMAND_ACK accepted for our ARM
    assert not h.see(STABILIZE, False, 0.6)  # not what was asked for
    assert h.see(GUIDED, True, 0.7)
    h.expect(1.0, mode=True)
    assert not h.see(STABILIZE, False, 4.1)  # too late for that ACK: confirm as any change


def test_replayed_heartbeats_and_positions_leave_the_vehicle_as_it_is() -> None:
    """Record a flight's datagrams, then replay every one of them between the live ones."""
    fleet, link = one_vehicle()
    ap = Autopilot()
    recorded: list[bytes] = []
    now = 0.0
    # On the ground, disarmed in STABILIZE, for 20 s; then armed in GUIDED and flying north.
    for k in range(600):
        now = 0.1 * k
        flying = k >= 200
        data = ap.position(1_000 + 100 * k, north_cm=max(0, k - 200) * 50)
        if k % 10 == 0:
            data += ap.heartbeat(GUIDED if flying else STABILIZE, ARMED if flying else DISARMED)
        data += ap.attitude()
        recorded.append(data)
        feed(fleet, link, data, now)
    v = fleet.vehicles[1]
    assert v.armed and v.mode == "GUIDED" and v.pos is not None
    last_ms = v.pos.time_boot_ms
    fleet.drain_notes()
    rng = random.Random(5)
    fixes = v.fixes
    for k in range(600, 1200):
        now = 0.1 * k
        data = ap.position(1_000 + 100 * k, north_cm=(k - 200) * 50)
        if k % 10 == 0:
            data += ap.heartbeat()
        feed(fleet, link, data, now)
        for _ in range(3):  # three replayed datagrams per live one
            feed(fleet, link, rng.choice(recorded), now + 0.01)
        assert v.pos.time_boot_ms == 1_000 + 100 * k  # the live position, never an old one
        assert v.pos.time_boot_ms >= last_ms
        last_ms = v.pos.time_boot_ms
        assert v.armed and v.mode == "GUIDED"
    events = {n.event for n in fleet.drain_notes()}
    assert "reboot" not in events and "mode" not in events
    assert v.fixes - fixes == 600


def test_random_datagrams_between_the_live_ones_hide_none_of_them() -> None:
    """Nine random datagrams (1-299 bytes, stray start markers) for each live one: all heard.

    A datagram's unfinished frame used to wait for the next datagram's bytes and swallow them:
    a third of the live heartbeats went missing, and with them the replay defence's contrast.
    """
    fleet, link = one_vehicle()
    ap = Autopilot()
    rng = random.Random(7)
    v = fleet.vehicles[1]
    beats = 0
    for k in range(600):
        now = 0.1 * k
        data = ap.position(1_000 + 100 * k)
        if k % 10 == 0:
            data += ap.heartbeat()
            beats += 1
        feed(fleet, link, data, now)
        assert v.pos is not None and v.pos.time_boot_ms == 1_000 + 100 * k
        for _ in range(9):
            feed(fleet, link, rng.randbytes(rng.randint(1, 299)), now + 0.005)
    assert v.fixes == 600 and v.armed and v.mode == "GUIDED"
    assert link.counters.decoded == 600 + beats
    assert link.counters.garbage_bytes > 0


# --- Input budget -----------------------------------------------------------------------------


def test_an_oversized_datagram_from_the_vehicles_address_does_not_take_its_positions() -> None:
    fleet, link = one_vehicle()
    ap = Autopilot()
    feed(fleet, link, ap.heartbeat() + ap.position(1_000), 0.0)
    big = (ap.position(0) * 2000)[:60_000]  # 60 kB from the vehicle's own address
    assert len(big) > MAX_INGRESS_DATAGRAM_BYTES
    feed(fleet, link, big, 0.05)
    assert link.counters.rejected["oversized_datagram"] == 1
    for k in range(1, 50):
        feed(fleet, link, ap.heartbeat() * (k % 10 == 0) + ap.position(1_000 + 100 * k), 0.1 * k)
        fleet.update(0.1 * k)
        assert fleet.vehicles[1].state is LinkState.HEALTHY
    assert fleet.vehicles[1].pos is not None and fleet.vehicles[1].pos.time_boot_ms == 5_900
    assert link.ingress_dropped == 0


def test_a_full_px4_onboard_stream_is_never_dropped() -> None:
    """~400 frames/s (mavlink-facts.md): 100 Hz ATTITUDE, 50 Hz positions and 250 others a second."""
    fleet, link = one_vehicle()
    ap = Autopilot(autopilot=12)
    positions = 0
    for ms in range(0, 10_000, 10):  # 10 s at 100 datagrams/s, 4 frames each
        data = ap.attitude() + ap.attitude() + ap.attitude()
        if ms % 20 == 0:
            data += ap.position(ms + 10)
            positions += 1
        if ms % 1000 == 0:
            data += ap.heartbeat(mc.px4_custom_mode(6), ARMED)
        feed(fleet, link, data, ms / 1000)
    c = link.counters
    assert link.ingress_dropped == 0
    assert c.decoded == positions + 10
    assert fleet.vehicles[1].fixes == positions


# --- PX4 --------------------------------------------------------------------------------------


def test_takeoff_in_each_autopilots_form() -> None:
    ardu = takeoff_command(False, 20.0, 0.1, 584.1)
    assert ardu.command == 22 and ardu.params == (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0)
    px4 = takeoff_command(True, 20.0, 0.1, 584.1)  # on the ground, home 584.0 m AMSL
    assert px4.command == 22
    assert all(math.isnan(px4.params[k]) for k in (3, 4, 5))  # yaw, lat, lon: as they are
    assert px4.params[6] == 604.0  # AMSL: home + 20 m


def test_px4_gets_positions_at_the_tick_rate_and_its_unused_streams_switched_off() -> None:
    fleet, link = one_vehicle()
    ap = Autopilot(autopilot=12)
    feed(fleet, link, ap.heartbeat(mc.px4_custom_mode(4, 3), DISARMED) + ap.position(1_000), 0.0)
    asked = []
    for k in range(1, 20):
        for o in fleet.poll(0.1 * k):
            if o.command.command == mc.MAV_CMD_SET_MESSAGE_INTERVAL:
                asked.append(o.command.params)
                ack = fg.frame_v2(77, bytes([0xFF, 0x01, 0x00]), 1, 1, ap.seq)
                ap.seq += 1
                feed(fleet, link, ack, 0.1 * k + 0.01)
    assert asked == [(33.0, 100_000.0)] + [(float(m), -1.0) for m in PX4_QUIET_IDS] \
        + [(246.0, 40_000.0)]  # ADSB_VEHICLE: traffic avoidance is on by default
    assert PX4_QUIET_IDS == (30, 31, 32, 105, 331)
    assert fleet.vehicles[1].interval_acked


def test_ardupilot_gets_only_its_position_rate() -> None:
    fleet, link = one_vehicle()
    ap = Autopilot()
    feed(fleet, link, ap.heartbeat() + ap.position(1_000), 0.0)
    cmds = [o.command for o in fleet.poll(0.1)]
    assert [(c.command, c.params) for c in cmds] == [(511, (33.0, 100_000.0))]


# --- Stale data -------------------------------------------------------------------------------


def test_a_stale_vehicle_that_was_obeying_setpoints_is_braked_until_its_link_is_silent() -> None:
    fleet, link = one_vehicle({"position_stale_s": 1.0, "position_lost_s": 5.0,
                               "heartbeat_timeout_s": 3.0})
    ap = Autopilot()
    for k in range(10):
        feed(fleet, link, ap.heartbeat() * (k == 0) + ap.position(1_000 + 100 * k), 0.1 * k)
    fleet.update(0.9)
    assert not fleet.snapshot(0.9).brake.any()
    # Positions stop; heartbeats go on (the link carries something) for 4 more seconds.
    for t in (1.5, 2.5, 3.5, 4.5):
        feed(fleet, link, ap.heartbeat(), t)
    brakes = []
    for k in range(10, 120):
        t = 0.1 * k
        fleet.update(t)
        brakes.append(bool(fleet.snapshot(t).brake[0]))
    states = fleet.vehicles[1].state
    assert states is LinkState.LOST
    first = brakes.index(True)
    last = len(brakes) - 1 - brakes[::-1].index(True)
    assert 1.85 <= 0.1 * (10 + first) <= 2.05  # from position_stale_s after the last fix ...
    # ... through lost (5.9 s), to heartbeat_timeout_s after the last heartbeat (4.5 s)
    assert 7.35 <= 0.1 * (10 + last) <= 7.55
    assert all(brakes[first:last + 1])
    assert np.count_nonzero(brakes) == last - first + 1


def test_on_a_lossy_link_the_safety_filter_keeps_room_for_the_autopilots_hold() -> None:
    """Heading for an obstacle at 10 m/s: with hold_s = 3 s the command can still be stopped in
    time if it is the last one heard (flown on 3 s, then braked); without, it cannot."""
    cfg = PlannerConfig()
    obstacles = Obstacles(np.array([[0.0, 0.0]]), np.array([20.0]))
    hold_s, settle_ticks = 3.0, 20  # the acceleration limit needs ~2 s to take the speed off
    room_kept = {}
    for hold in (None, np.array([hold_s])):
        p = Planner(cfg, obstacles)
        pos, vel = np.array([[-70.0, 0.0, 10.0]]), np.array([[10.0, 0.0, 0.0]])
        ok = []
        for k in range(80):
            inp = FleetInput(np.array([1]), pos, vel, np.array([[300.0, 0.0, 10.0]]), np.zeros(1),
                             np.ones(1, bool), None, hold)
            v = p.step(inp, 0.1).v_cmd
            d = float(np.hypot(*pos[0, :2]))
            along = max(float(v[0, :2] @ (-pos[0, :2] / d)), 0.0)  # towards the disk
            gap = d - 20.0 - cfg.safety_margin_m
            if k >= settle_ticks:
                ok.append(along * hold_s + along**2 / (2 * cfg.safety_decel_mps2) <= gap + 0.5)
            pos, vel = pos + v * 0.1, v
        room_kept[hold is not None] = all(ok)
    assert room_kept == {True: True, False: False}


def test_refused_input_is_reported_as_one_line_of_counts_since_the_last() -> None:
    core = DaemonCore(parse_config(header() + vehicle(1, udpin(14550), goal=(100.0, 0.0, 20.0))))
    name = next(iter(core.links))
    ap = Autopilot()
    core.receive(name, ADDR, ap.heartbeat() + ap.position(2_000), 0.0)
    for k in range(5):
        core.receive(name, ADDR, ap.position(1_000 + k), 0.1)  # older than the one taken
    core.receive(name, ADDR, bytes(MAX_INGRESS_DATAGRAM_BYTES + 1), 0.2)
    assert core.rejections_line() == "oversized_datagram=1, position_out_of_order=5"
    assert core.rejections_line() == ""  # nothing new since
    core.receive(name, ADDR, ap.position(1_500), 0.3)
    assert core.rejections_line() == "position_out_of_order=1"


def test_a_stopping_daemon_hands_px4_in_offboard_over_to_hold_and_leaves_ardupilot_be() -> None:
    cfg = parse_config(header() + vehicle(1, udpin(14550), goal=(100.0, 0.0, 20.0))
                       + vehicle(2, udpin(14550), goal=(0.0, 100.0, 20.0)))
    core = DaemonCore(cfg)
    name = next(iter(core.links))
    px4, ardu = Autopilot(1, autopilot=12), Autopilot(2)
    core.receive(name, ADDR, px4.heartbeat(mc.px4_custom_mode(6), ARMED) + px4.position(1_000), 0.0)
    core.receive(name, ("127.0.0.1", 5001), ardu.heartbeat() + ardu.position(1_000), 0.0)
    out = core.hand_over([1, 2])
    parser = mavlink.MAVLink(None)
    msgs = [m for _, _, data in out for m in parser.parse_buffer(data) or []]
    assert [(m.target_system, m.command, m.param1, m.param2, m.param3) for m in msgs] == [
        (1, 176, 1.0, 4.0, 3.0)]  # DO_SET_MODE custom, AUTO (4), LOITER (3): PX4's Hold


def test_routed_stations_and_newer_dialect_ids_are_counted_not_refused() -> None:
    # Measured on both SITLs: ArduPilot and PX4 route a ground station's HEARTBEAT (1 Hz) to
    # the daemon's link, and PX4 main sends ids newer than our dialect (CURRENT_MODE, 436).
    core = DaemonCore(parse_config(header() + vehicle(1, udpin(14550), goal=(100.0, 0.0, 20.0))))
    name = next(iter(core.links))
    ap = Autopilot()
    core.receive(name, ADDR, ap.heartbeat() + ap.position(2_000), 0.0)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
    frame = bytearray(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs))
    frame[7:10] = (436).to_bytes(3, "little")  # an id our dialect does not know
    core.receive(name, ADDR, hb + bytes(frame), 0.1)
    assert core.rejections_line() == ""
    assert core.fleet.routed["heartbeat"] == 1
    other = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)  # an autopilot not configured
    core.receive(name, ADDR, other.heartbeat_encode(2, 3, 0, 0, 4).pack(other), 0.2)
    assert core.rejections_line() == "unknown_sysid=1"
