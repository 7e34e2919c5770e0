"""Fuzz the daemon's input path (sans-IO: Link parsing -> MavlinkPeer -> Fleet -> Planner).

Every datagram, however hostile, must leave the core running, keep the planner's arrays
finite and end up counted: each frame the splitter finds is decoded or counted by reason.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks import fuzzgen as fg
from companion import mavlink as mc
from companion.config import parse_config
from companion.fleet import Fleet
from companion.planner import FleetInput, Planner
from companion.scenario import obstacles_of
from companion.transport import DECODED_FRAMES_PER_VEHICLE_S, INGRESS_BURST_S, LinkCore
from tests.configs import header, obstacle, udpin, vehicle

CFG = (header()
       + vehicle(1, udpin(14550), goal=(100.0, 0.0, 20.0))
       + vehicle(2, udpin(14550), goal=(0.0, 100.0, 20.0))
       + vehicle(3, udpin(14550), goal=(-100.0, 0.0, 20.0))
       + obstacle((50.0, 50.0), 10.0))
PARSED = parse_config(CFG)
SETTINGS = settings(max_examples=2000, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
ADDR_A = ("127.0.0.1", 5000)
ADDR_B = ("127.0.0.1", 5001)  # an impostor's address


def valid_frames() -> list[bytes]:
    """A few well-formed frames from vehicle 1 (the seeds mutations start from)."""
    return [
        fg.frame_v2(0, fg.heartbeat_payload(4), 1, 1),
        fg.frame_v2(33, fg.gpi_payload(1000, -353632610, 1491652300, 604000, 20000, 100, 0, 0,
                                       9000), 1, 1, 1),
        fg.frame_v2(77, bytes([0xFF, 0x01, 0x00]), 1, 1, 2),
        fg.frame_v2(253, bytes([4]) + b"PreArm: hello".ljust(50, b"\0"), 1, 1, 3),
        fg.encode(fg.mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0), 1, 1),
    ]


VALID = valid_frames()


class Rig:
    """The daemon's core without sockets: one shared link, the fleet and the planner."""

    def __init__(self, plan: bool = False) -> None:
        self.plan = plan
        self.cfg = PARSED
        self.fleet = Fleet(self.cfg)
        self.now = 0.0
        # Fuzzing feeds far faster than real time: an unbounded ingress budget here (the
        # budget has its own test below), so every datagram reaches the parser.
        self.link = LinkCore("udpin:127.0.0.1:14550", mc.MavlinkPeer, n_vehicles=10**6)
        assert self.fleet.frame is not None
        self.planner = Planner(self.cfg.planner, obstacles_of(self.cfg, self.fleet.frame))

    def _sink(self, events: list[mc.Event]) -> None:
        for ev in events:
            check_event(ev)
            self.fleet.handle(ev, self.now)

    def feed(self, data: bytes, addr: Any = ADDR_A) -> None:
        self.now += 0.01
        self._sink(self.link.receive(data, addr, self.now))
        self.fleet.update(self.now)
        snap = self.fleet.snapshot(self.now)
        for arr in (snap.pos, snap.vel, snap.travelled_m, snap.extra_radius_m):
            assert np.all(np.isfinite(arr)), arr
        if self.plan and snap.ids.shape[0]:
            out = self.planner.step(FleetInput(snap.ids, snap.pos, snap.vel, snap.goals,
                                               snap.travelled_m, snap.controllable,
                                               snap.extra_radius_m), 0.1)
            assert np.all(np.isfinite(out.v_cmd))
            assert np.all(np.linalg.norm(out.v_cmd[:, :2], axis=1)
                          <= self.cfg.planner.max_speed_mps + 1e-6)
        self.fleet.poll(self.now)
        self.fleet.drain_notes()


def check_event(ev: mc.Event) -> None:
    """What reaches the fleet is in range (the plausibility limits of companion.mavlink)."""
    if isinstance(ev, mc.GlobalPosition):
        assert -90.0 <= ev.lat_deg <= 90.0 and -180.0 <= ev.lon_deg <= 180.0
        assert abs(ev.alt_m) <= mc.MAX_ABS_ALT_M and abs(ev.rel_alt_m) <= mc.MAX_ABS_ALT_M
        assert all(abs(v) <= mc.MAX_ABS_SPEED_MPS for v in ev.vel_ned_mps)
        assert ev.hdg_rad is None or 0.0 <= ev.hdg_rad <= 2 * math.pi + 1e-9
    assert 0 <= ev.sysid <= 255


def accounted(c: mc.LinkCounters) -> int:
    """Frames with a fate: decoded, dropped by id, or rejected for a counted reason."""
    return (c.decoded + c.dropped_unwanted + c.unknown_id + c.bad_crc + c.bad_signature
            + sum(c.rejected.values()))


def fly_healthy(rig: Rig) -> None:
    """Vehicle 1 healthy in GUIDED at 20 m, so later hostile input hits a flying vehicle."""
    rig.feed(VALID[0])
    rig.feed(VALID[1])


# --- Strategies -------------------------------------------------------------------------------

mutated = st.builds(
    lambda f, cuts, flips: bytes(_flip(f, flips)[:cuts]),
    st.sampled_from(VALID), st.integers(0, 80),
    st.lists(st.tuples(st.integers(0, 79), st.integers(1, 255)), max_size=4))


def _flip(f: bytes, flips: list[tuple[int, int]]) -> bytearray:
    b = bytearray(f)
    for i, x in flips:
        if i < len(b):
            b[i] ^= x
    return b


any_value_frame = st.builds(
    fg.frame_v2, st.sampled_from((*fg.DAEMON_IDS, 30, 24, 1033024)), st.binary(max_size=255),
    st.sampled_from((1, 2, 3, 4, 250, 255, 0)), st.sampled_from((1, 0, 191)),
    st.integers(0, 255))

i32 = st.one_of(st.sampled_from(fg.HOSTILE_INTS), st.integers(-(2**31), 2**31 - 1))
hostile_gpi = st.builds(
    lambda sysid, *v: fg.frame_v2(33, fg.gpi_payload(*v), sysid, 1),
    st.sampled_from((1, 2, 3, 9)), st.integers(0, 2**32 - 1), i32, i32, i32, i32,
    st.integers(-(2**15), 2**15 - 1), st.integers(-(2**15), 2**15 - 1),
    st.integers(-(2**15), 2**15 - 1), st.integers(0, 65535))

datagram = st.one_of(st.binary(max_size=300), mutated, any_value_frame, hostile_gpi,
                     st.lists(st.one_of(mutated, any_value_frame, hostile_gpi), max_size=6)
                     .map(b"".join))


# --- Tests ------------------------------------------------------------------------------------


@settings(SETTINGS, max_examples=3000)
@given(st.lists(datagram, min_size=1, max_size=8))
def test_hostile_datagrams_never_crash_and_every_frame_is_counted(dgrams: list[bytes]) -> None:
    rig = Rig(plan=True)
    fly_healthy(rig)
    for d in dgrams:
        rig.feed(d)
    c = rig.link.counters
    assert accounted(c) == c.frames
    assert c.bytes_in == sum(map(len, [*VALID[:2], *dgrams]))


@settings(SETTINGS, max_examples=1000)
@given(st.lists(datagram, min_size=1, max_size=8))
def test_after_any_hostile_datagrams_the_next_real_one_is_heard_whole(dgrams: list[bytes]) -> None:
    peer = mc.MavlinkPeer()
    for d in dgrams:
        peer.receive(d, datagram=True)
    real = fg.frame_v2(0, fg.heartbeat_payload(4), 1, 1) + VALID[1]
    got = peer.receive(real, datagram=True)
    assert [type(e) for e in got] == [mc.Heartbeat, mc.GlobalPosition], got


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 2**32 - 1), st.integers(-50_000, 50_000)),
                min_size=2, max_size=12))
def test_time_going_backwards_never_moves_a_vehicle_back(
        stamps: list[tuple[int, int]]) -> None:
    """Positions older (time_boot_ms) than one already used are dropped and counted."""
    rig = Rig()
    rig.feed(VALID[0])
    used: list[int] = []
    for t_ms, north_cm in stamps:
        lat = -353632610 + north_cm  # 1e-7 deg ~ 1.1 cm
        rig.feed(fg.frame_v2(33, fg.gpi_payload(t_ms, lat, 1491652300, 604000, 20000, 0, 0, 0,
                                                0), 1, 1))
        v = rig.fleet.vehicles[1]
        assert v.pos is not None
        used.append(v.pos.time_boot_ms)
    # The time of the position in use never runs backwards by less than a reboot gap.
    for a, b in itertools.pairwise(used):
        assert b >= a or a - b > 10_000


@SETTINGS
@given(st.lists(hostile_gpi, min_size=1, max_size=4), st.integers(1, 3))
def test_an_impostor_address_cannot_take_over_a_system_id(frames: list[bytes], victim: int) -> None:
    """A second sender claiming a heard system id is rejected, counted, and never routed to."""
    rig = Rig()
    rig.feed(fg.frame_v2(0, fg.heartbeat_payload(4), victim, 1), ADDR_A)
    before = rig.link.counters.rejected["sysid_conflict"]
    for f in frames:
        rig.feed(f, ADDR_B)
        rig.feed(fg.frame_v2(0, fg.heartbeat_payload(4), victim, 1), ADDR_B)
    assert rig.link._route[victim] == ADDR_A
    assert rig.link.counters.rejected["sysid_conflict"] > before


@SETTINGS
@given(st.lists(st.sampled_from(fg.HOSTILE_INTS), min_size=9, max_size=9))
def test_hostile_position_values_are_rejected_by_reason(v: list[int]) -> None:
    rig = Rig()
    rig.feed(fg.frame_v2(33, fg.gpi_payload(*v), 1, 1))
    c = rig.link.counters
    p = rig.fleet.vehicles[1].pos
    if p is None:
        assert sum(c.rejected.values()) == 1
        assert set(c.rejected) <= {"position_no_fix", "position_latlon_range",
                                   "position_alt_range", "position_speed_range"}
    else:
        check_event(p)


def test_a_flooding_sender_is_cut_at_its_budget_and_others_still_get_through() -> None:
    rig = Rig()
    link = LinkCore("udpin:127.0.0.1:14550", mc.MavlinkPeer, n_vehicles=3)
    flood = fg.frame_v2(0, fg.heartbeat_payload(4), 2, 1) * 60  # ~1.3 kB datagrams
    for k in range(200):  # 200 datagrams within 20 ms
        rig._sink(link.receive(flood, ADDR_B, k * 1e-4))
    # Decoding stops once the sender's budget (DECODED_FRAMES_PER_VEHICLE_S x 3 vehicles,
    # one second deep) is spent: the rest is dropped unread, at one datagram's overshoot.
    rate = DECODED_FRAMES_PER_VEHICLE_S * 3
    budget = rate * INGRESS_BURST_S + rate * 0.02  # the bucket, plus its refill over 20 ms
    assert link.counters.wanted <= budget + 60
    assert link.ingress_dropped >= 200 - (budget + 60) // 60
    rig._sink(link.receive(VALID[0], ADDR_A, 0.02))  # vehicle 1 from its own address: not starved
    assert link._route[1] == ADDR_A and link._route[2] == ADDR_B
