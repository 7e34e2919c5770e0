"""Pure tier: fleet link states, ENU conversion, travelled distance and auto-takeoff, no IO."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pytest

from companion import mavlink as mc
from companion.config import Config, GeoPoint, parse_config
from companion.fleet import Fleet, LinkState
from companion.takeoff import AutoTakeoff, TakeoffState
from tests.configs import TomlValue, header, udpin, vehicle

LAT0, LON0, ALT0 = 47.0, 8.0, 400.0
M_PER_DEG_LAT = 111_195.0  # near 47 deg; only used with loose tolerances

DAEMON: Mapping[str, TomlValue] = {"heartbeat_timeout_s": 3.0, "position_stale_s": 1.0,
                                  "position_lost_s": 5.0, "stale_radius_growth_mps": 10.0}
VEHICLES = (vehicle(1, udpin(14550), goal=(100.0, 0.0, 20.0))
            + vehicle(2, udpin(14550), goal=(0.0, 100.0, 20.0)))


def cfg(daemon: Mapping[str, TomlValue] | None = None) -> Config:
    """Two vehicles on one link, ``daemon`` keys added to the [daemon] table."""
    return parse_config(header(origin=GeoPoint(LAT0, LON0, ALT0), daemon={**DAEMON, **(daemon or {})})
                        + VEHICLES)


def hb(sysid: int, custom: int = mc.COPTER_GUIDED, armed: bool = True, ap: int = 3) -> mc.Heartbeat:
    base = 1 | (128 if armed else 0)
    return mc.Heartbeat(sysid, 1, ap, 2, base, custom, 4, armed, mc.mode_name(ap, custom))


def gp(sysid: int, north_m: float = 0.0, up_m: float = 0.0, t_ms: int = 0,
       vel: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> mc.GlobalPosition:
    return mc.GlobalPosition(sysid, 1, t_ms, LAT0 + north_m / M_PER_DEG_LAT, LON0, ALT0 + up_m,
                             up_m, vel, None)


def test_link_states_each_transition_noted_once() -> None:
    f = Fleet(cfg())
    v = f.vehicles[1]

    def state() -> LinkState:
        return v.state

    assert state() is LinkState.CONNECTING
    f.handle(hb(1), 0.0)
    f.handle(gp(1), 0.0)
    for t in (0.1, 0.2, 0.5):
        f.update(t)
    assert state() is LinkState.HEALTHY
    f.update(1.5)
    f.update(1.6)
    assert state() is LinkState.STALE
    f.update(5.5)
    assert state() is LinkState.LOST
    f.handle(hb(1), 6.0)
    f.handle(gp(1, t_ms=6000), 6.0)
    f.update(6.0)
    assert state() is LinkState.HEALTHY
    links = [n.detail for n in f.drain_notes() if n.event == "link"]
    assert [d.split(" (")[0] for d in links] == [
        "connecting -> healthy", "healthy -> stale", "stale -> lost", "lost -> healthy"]


def test_heartbeat_timeout_makes_stale() -> None:
    f = Fleet(cfg())
    f.handle(hb(1), 0.0)
    for k in range(40):
        f.handle(gp(1), k * 0.1)
    f.update(3.5)
    assert f.vehicles[1].state is LinkState.STALE


def test_enu_conversion_and_velocity() -> None:
    f = Fleet(cfg())
    f.handle(hb(1), 0.0)
    f.handle(gp(1, north_m=50.0, up_m=10.0, vel=(1.0, 2.0, -0.5)), 0.0)
    f.update(0.0)
    s = f.snapshot(0.0)
    assert list(s.ids) == [1]
    assert s.pos[0] == pytest.approx([0.0, 50.0, 10.0], abs=0.5)
    assert s.vel[0] == pytest.approx([2.0, 1.0, 0.5])  # NED (n, e, d) -> ENU (e, n, -d)
    assert s.goals[0] == pytest.approx([100.0, 0.0, 20.0])
    assert bool(s.controllable[0])


def test_first_fix_becomes_origin() -> None:
    f = Fleet(parse_config(header(origin=None, daemon=DAEMON) + VEHICLES))
    assert f.frame is None
    f.handle(hb(2), 0.0)
    f.handle(gp(2, north_m=30.0), 0.0)
    f.update(0.0)
    s = f.snapshot(0.0)
    assert s.pos[0] == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    assert any(n.event == "origin" for n in f.drain_notes())


def test_travelled_accumulates_and_ignores_jumps(tmp_path: Path) -> None:
    f = Fleet(cfg())
    f.handle(hb(1), 0.0)
    t = 0.0
    north = (10.0, 0.0, 0.0)  # NED m/s
    for k in range(11):  # 10 m in 1 m steps at 10 Hz
        t = k * 0.1
        f.handle(gp(1, north_m=float(k), vel=north, t_ms=k * 100), t)
        f.snapshot(t)
        f.snapshot(t)  # a tick without a new fix adds nothing
    f.handle(gp(1, north_m=1000.0, vel=north, t_ms=1100), t + 0.1)  # 990 m in 0.1 s: a glitch
    f.snapshot(t + 0.1)
    f.handle(gp(1, north_m=1001.0, vel=north, t_ms=1200), t + 0.2)
    f.snapshot(t + 0.2)
    assert f.travelled[0] == pytest.approx(11.0, abs=0.3)
    f.save_travelled(str(tmp_path))
    g = Fleet(cfg())
    g.load_travelled(str(tmp_path))
    assert g.travelled[0] == pytest.approx(f.travelled[0])


@pytest.mark.parametrize("speed", [0.0, 5.0])
def test_gnss_noise_does_not_count_as_travel(speed: float) -> None:
    # 2 m sigma position noise at 10 Hz: 60 s of fixes while hovering or flying north at 5 m/s.
    f = Fleet(cfg())
    f.handle(hb(1), 0.0)
    rng = np.random.default_rng(1)
    for k in range(600):
        t = k * 0.1
        noise = float(rng.normal(0.0, 2.0))
        f.handle(gp(1, north_m=speed * t + noise, vel=(speed, 0.0, 0.0), t_ms=k * 100), t)
        f.snapshot(t)
    true_path = speed * 59.9
    # Summing the noisy steps would give about 2 * 2 m / sqrt(pi) per fix: ~1350 m here.
    assert f.travelled[0] <= true_path + 1.0
    assert f.travelled[0] >= 0.8 * true_path


def test_stale_vehicle_repels_with_growing_radius_and_is_not_controllable() -> None:
    f = Fleet(cfg())
    f.handle(hb(1), 0.0)
    f.handle(gp(1), 0.0)
    f.update(0.5)
    assert f.snapshot(0.5).extra_radius_m[0] == 0.0
    f.update(2.0)
    s = f.snapshot(2.0)
    assert not s.controllable[0]
    assert s.extra_radius_m[0] == pytest.approx(20.0)


@pytest.mark.parametrize(
    ("custom", "armed", "ap", "ok"),
    [(mc.COPTER_GUIDED, True, 3, True), (mc.COPTER_LOITER, True, 3, False),
     (mc.COPTER_GUIDED, False, 3, False), (mc.px4_custom_mode(6), True, 12, True),
     (mc.px4_custom_mode(4, 3), True, 12, False)],
)
def test_pilot_authority(custom: int, armed: bool, ap: int, ok: bool) -> None:
    f = Fleet(cfg())
    f.handle(hb(1, custom, armed, ap), 0.0)
    f.handle(gp(1), 0.0)
    f.update(0.0)
    assert f.vehicles[1].controllable() is ok
    assert f.snapshot(0.0).controllable.tolist() == [ok]  # the planner's vectorised view agrees


def test_silent_vehicles_are_dead_reckoned_by_their_autopilots_timeout() -> None:
    # Both fly north at 5 m/s and fall silent at t = 0. ArduCopter holds the velocity target
    # 3 s (GUID_TIMEOUT), PX4 1 s (COM_OF_LOSS_T); then each brakes at 2.5 m/s^2 (2 s to rest).
    f = Fleet(cfg())
    f.handle(hb(1), 0.0)
    f.handle(hb(2, mc.px4_custom_mode(6), True, mc.MAV_AUTOPILOT_PX4), 0.0)
    for sysid in (1, 2):
        f.handle(gp(sysid, vel=(5.0, 0.0, 0.0)), 0.0)
    f.update(4.0)
    s = f.snapshot(4.0)
    # ArduCopter: 5 x 3 + (5 x 1 - 1.25 x 1^2) = 18.75 m; PX4: 5 x 1 + (5 x 2 - 1.25 x 2^2) = 10 m.
    assert s.pos[:, 1].tolist() == pytest.approx([18.75, 10.0], abs=0.05)
    assert s.vel[:, 1].tolist() == pytest.approx([2.5, 0.0], abs=1e-9)


def test_not_controllable_while_its_takeoff_runs() -> None:
    f = Fleet(cfg({"auto_takeoff": True}))
    f.handle(hb(1), 0.0)  # armed in GUIDED: controllable, but the take-off has not finished
    f.handle(gp(1), 0.0)
    f.update(0.0)
    t = f.vehicles[1].takeoff
    assert t is not None and t.in_progress
    assert f.snapshot(0.0).controllable.tolist() == [False] == [f.vehicles[1].controllable()]
    t.state = TakeoffState.FLYING
    assert f.snapshot(0.0).controllable.tolist() == [True] == [f.vehicles[1].controllable()]


def test_message_interval_retried_until_ack() -> None:
    f = Fleet(cfg())
    f.handle(hb(1), 0.0)
    f.handle(gp(1), 0.0)
    sent = []
    for k in range(30):
        t = k * 0.1
        f.handle(hb(1), t)
        f.handle(gp(1), t)
        f.update(t)
        for o in f.poll(t):
            if o.sysid == 1 and o.command.command == mc.MAV_CMD_SET_MESSAGE_INTERVAL:
                sent.append((round(t, 1), o.command.params))
        if k == 25:
            f.handle(mc.CommandAck(1, 1, 511, 0, 250, 191), t)
    # 0.0, 1.0, 2.0; acked at 2.5; then ADSB_VEHICLE (traffic avoidance is on by default).
    assert sent == [(0.0, (33.0, 100000.0)), (1.0, (33.0, 100000.0)), (2.0, (33.0, 100000.0)),
                    (2.6, (246.0, 40000.0))]


@pytest.mark.parametrize(("adsb", "asked"), [("", [33.0, 246.0]), ("[adsb]\nenabled = false\n", [33.0]),
                                             ("[adsb]\nstream_rate_hz = 4\n", [33.0, 246.0])])
def test_adsb_vehicle_is_asked_for_only_when_traffic_is_avoided(adsb: str, asked: list[float]) -> None:
    # ArduCopter sends ADSB_VEHICLE on a link only when that link asks (MAVn_ADSB is 0).
    f = Fleet(parse_config(header(origin=GeoPoint(LAT0, LON0, ALT0), daemon=DAEMON)
                           + adsb + vehicle(1, udpin(14550), goal=(100.0, 0.0, 20.0))))
    got = []
    for k in range(10):
        t = float(k)
        f.handle(hb(1), t)
        f.handle(gp(1), t)
        f.update(t)
        for o in f.poll(t):
            if o.command.command == mc.MAV_CMD_SET_MESSAGE_INTERVAL:
                got.append(o.command.params)
                f.handle(mc.CommandAck(1, 1, 511, 4 if o.command.params[0] == 246 else 0, 250, 191), t)
    assert [p[0] for p in got] == asked
    if 246.0 in asked:
        assert got[-1][1] == (250000.0 if "4" in adsb else 40000.0)
        notes = [n.detail for n in f.drain_notes() if n.event == "interval"]
        assert "ADSB_VEHICLE refused the rate asked (result 4): no manned traffic will be heard " \
               "from this vehicle" in notes


def test_unknown_system_noted_once() -> None:
    f = Fleet(cfg())
    f.handle(hb(9), 0.0)
    f.handle(hb(9), 0.1)
    assert [n.event for n in f.drain_notes()] == ["reject"]


# --- Auto-takeoff: the stub's ArduCopter readiness (arming before take-off works) ---------


class FakeCopter:
    """Tiny ArduCopter readiness model: take-off refused before takeoff_ready_s, auto-disarm."""

    def __init__(self, takeoff_ready_s: float, disarm_s: float = 10.0) -> None:
        self.mode = 0
        self.armed = False
        self.alt = 0.0
        self.armed_at = 0.0
        self.flying = False
        self.ready = takeoff_ready_s
        self.disarm_s = disarm_s
        self.disarms = 0

    def command(self, cmd: int, params: tuple[float, ...], now: float) -> int:
        if cmd == mc.MAV_CMD_DO_SET_MODE:
            self.mode = int(params[1])
            return 0
        if cmd == mc.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed, self.armed_at = True, now
            return 0
        if cmd == mc.MAV_CMD_NAV_TAKEOFF:
            if now < self.ready or not self.armed or self.mode != 4:
                return 4
            self.flying = True
            return 0
        return 3

    def step(self, now: float, dt: float) -> None:
        if self.armed and not self.flying and now - self.armed_at > self.disarm_s:
            self.armed = False
            self.disarms += 1
        if self.flying:
            self.alt = min(self.alt + 2.0 * dt, 20.0)

    def hb(self) -> mc.Heartbeat:
        return hb(1, self.mode, self.armed)


@pytest.mark.parametrize("ready_s", [0.0, 4.0, 15.0])
def test_takeoff_sequence_retries_and_starts_over(ready_s: float) -> None:
    sm = AutoTakeoff(1, 20.0)
    fc = FakeCopter(ready_s)
    t, dt = 0.0, 0.1
    seen: set[TakeoffState] = set()
    while t < 60.0 and sm.state is not TakeoffState.FLYING:
        for c in sm.step(t, fc.hb(), fc.alt):
            r = fc.command(c.command, c.params, t)
            sm.on_ack(mc.CommandAck(1, 1, c.command, r, 250, 191))
        seen.add(sm.state)
        fc.step(t, dt)
        t += dt
    assert sm.state is TakeoffState.FLYING
    assert fc.alt >= 18.0
    notes = " | ".join(sm.notes)
    if ready_s > 10.0:
        assert fc.disarms >= 1  # it disarmed itself while take-off was refused, and we re-armed
    if ready_s > 0.0:
        assert "refused" in notes


def test_takeoff_hands_off_when_already_flying_in_loiter() -> None:
    sm = AutoTakeoff(1, 20.0)
    assert sm.step(0.0, hb(1, mc.COPTER_LOITER, True), 20.0) == []
    assert sm.state is TakeoffState.HANDS_OFF
    assert sm.step(1.0, hb(1, mc.COPTER_GUIDED, False), 0.0) == []


def test_takeoff_px4_goes_offboard_after_streaming() -> None:
    sm = AutoTakeoff(1, 10.0)
    loiter = mc.px4_custom_mode(4, 3)
    assert [c.command for c in sm.step(0.0, hb(1, loiter, False, 12), 0.0)] == [400]
    assert [c.command for c in sm.step(0.1, hb(1, loiter, True, 12), 0.0)] == [22]
    sm.on_ack(mc.CommandAck(1, 1, 22, 0, 250, 191))
    sm.step(0.2, hb(1, mc.px4_custom_mode(4, 2), True, 12), 1.0)
    assert sm.state is TakeoffState.CLIMB
    sm.step(5.0, hb(1, loiter, True, 12), 9.5)
    assert sm.wants_stream
    assert sm.step(5.5, hb(1, loiter, True, 12), 9.5) == []  # stream first for 1 s
    cmds = sm.step(6.1, hb(1, loiter, True, 12), 9.5)
    assert [(c.command, c.params[1]) for c in cmds] == [(176, 6)]
    sm.step(6.5, hb(1, mc.px4_custom_mode(6), True, 12), 9.5)
    assert not sm.in_progress


def test_snapshot_shapes_empty() -> None:
    f = Fleet(cfg())
    s = f.snapshot(0.0)
    assert s.pos.shape == (0, 3) and s.ids.dtype == np.int64


def test_a_reboot_in_flight_starts_the_takeoff_over_a_landing_does_not() -> None:
    f = Fleet(cfg({"auto_takeoff": True, "takeoff_alt_m": 20.0}))
    v = f.vehicles[1]
    assert v.takeoff is not None
    v.takeoff.state = TakeoffState.FLYING  # taken off earlier
    f.handle(hb(1), 0.0)
    f.handle(gp(1, up_m=20.0, t_ms=60_000), 0.0)
    f.update(0.1)
    f.poll(0.1)
    assert v.was_flying
    # The autopilot reboots: silent for a second, then a new boot (time near zero, counting
    # up with our clock), heartbeats disarmed in STABILIZE. Believed after five fixes of it
    # and a heartbeat (companion.replay).
    for k in range(26):
        t = 2.0 + 0.1 * k
        # A change of state is believed when seen again 1.5 s later on our clock and on the
        # vehicle's (positions taken since it was first seen: from the fifth fix of the boot).
        if k in (0, 25):
            f.handle(hb(1, 0, False), t)
        f.handle(gp(1, up_m=0.0, t_ms=1_000 + 100 * k), t)
    assert v.takeoff.state is TakeoffState.WAIT
    assert [n.event for n in f.drain_notes()].count("reboot") == 1
    f.update(4.6)
    cmds = [o.command.command for o in f.poll(4.6) if o.sysid == 1]
    assert mc.MAV_CMD_DO_SET_MODE in cmds  # the sequence starts over: GUIDED first
    # A vehicle that simply lands (disarms, same boot) is left on the ground.
    g = Fleet(cfg({"auto_takeoff": True}))
    w = g.vehicles[1]
    assert w.takeoff is not None
    w.takeoff.state = TakeoffState.FLYING
    g.handle(hb(1), 0.0)
    g.handle(gp(1, up_m=20.0, t_ms=60_000), 0.0)
    g.update(0.1)
    g.poll(0.1)
    g.handle(hb(1, mc.COPTER_LAND, False), 5.0)
    for k in range(1, 5):  # positions on, 1.5 s on the vehicle's clock too
        g.handle(gp(1, up_m=0.0, t_ms=65_000 + 500 * k), 5.0 + 0.5 * k)
    g.handle(hb(1, mc.COPTER_LAND, False), 7.0)  # a change of state is believed when seen again
    assert w.takeoff.state is TakeoffState.HANDS_OFF
