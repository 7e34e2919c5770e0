"""Fuzz the stub's sans-IO vehicle (an input path of every integration test) like the daemon's.

Hostile bytes go to a vehicle hovering in GUIDED; it must never raise, its true state must
stay finite and physical, and what it does not accept is counted.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks import fuzzgen as fg
from tests.stub_harness import DT, Harness, fly_to_hover

MAX_SPEED_MPS = 30.0  # far above anything the point-mass model can reach from a setpoint


def hovering() -> Harness:
    h = Harness(2)
    fly_to_hover(h, h.peer("gcs"))
    return h


_current: list[Harness] = []


def hovering_now() -> Harness:
    """The shared hovering harness; flown again once hostile commands landed or disarmed it.

    Flying to hover per example would cost ~50 ms; reusing the vehicle also lets state that
    earlier inputs left behind meet later ones.
    """
    if _current:
        h = _current[0]
        v = h.vehicles[0]
        if v.mode_name == "GUIDED" and v.armed and v.height_m() > 2.0 and h.t < 10_000.0:
            return h
        _current.clear()
    _current.append(hovering())
    return _current[0]

f32 = st.one_of(st.sampled_from(fg.HOSTILE_FLOATS), st.floats(width=32))
setpoint = st.builds(
    lambda vals, mask, frame, target: fg.frame_v2(
        84, fg.setpoint_payload(tuple(vals), target, mask, frame), 255, 190),
    st.lists(f32, min_size=11, max_size=11),
    st.sampled_from((3527, 3576, 2503, 1479, 0, 65535, 4095)) | st.integers(0, 65535),
    st.sampled_from((1, 7, 8, 9, 0, 255)), st.sampled_from((0, 1, 2, 255)))
command = st.builds(
    lambda cmd, params, target: fg.frame_v2(76, fg.command_long_payload(cmd, tuple(params),
                                                                       target), 255, 190),
    st.sampled_from((22, 176, 400, 511, 512, 246, 20, 21, 410, 520, 11, 65535))
    | st.integers(0, 65535),
    st.lists(f32, min_size=7, max_size=7), st.sampled_from((0, 1, 2)))
any_value = st.builds(fg.frame_v2, st.sampled_from(fg.STUB_IDS), st.binary(max_size=255),
                      st.sampled_from((255, 250, 1)), st.sampled_from((190, 191, 1)),
                      st.integers(0, 255))
valid = [fg.frame_v2(84, fg.setpoint_payload((0, 0, 0, 1.0, 2.0, 0, 0, 0, 0, 0, 0)), 255, 190),
         fg.frame_v2(76, fg.command_long_payload(511, (33.0, 100000.0)), 255, 190)]
mutated = st.builds(lambda f, n, i, x: bytes(_flip(f, i, x))[:n], st.sampled_from(valid),
                    st.integers(0, 70), st.integers(0, 69), st.integers(0, 255))


def _flip(f: bytes, i: int, x: int) -> bytearray:
    b = bytearray(f)
    b[i % len(b)] ^= x
    return b


datagram = st.one_of(setpoint, command, any_value, mutated, st.binary(max_size=200),
                     st.lists(st.one_of(setpoint, command, any_value), max_size=5).map(b"".join))


@settings(max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(datagram, min_size=1, max_size=5), st.booleans())
def test_hostile_input_keeps_the_stub_vehicle_sane(dgrams: list[bytes], bytewise: bool) -> None:
    h = hovering_now()
    v = h.vehicles[0]
    before = v.counters.received
    for d in dgrams:
        if bytewise:
            for k in range(len(d)):
                v.receive_bytes(d[k : k + 1], h.t, "gcs")
        else:
            v.receive_bytes(d, h.t, "gcs")
        h.t += DT
        h.world.step(h.t)
        for veh in h.vehicles:
            veh.tick(h.t)
        h.collect()
    for i in range(2):
        assert np.all(np.isfinite(h.world.pos[i])) and np.all(np.isfinite(h.world.vel[i]))
        assert float(np.linalg.norm(h.world.vel[i])) < MAX_SPEED_MPS
        assert h.world.pos[i][2] >= h.world.ground[i] - 1e-6
    c = v.counters
    assert c.setpoints_dropped <= c.setpoints <= c.received
    assert c.received >= before
    assert math.isfinite(v.height_m())
