"""Behavioural probes of an autopilot, one set run against the stub and the real autopilots.

Each probe is a function taking a ``Target`` (tests/probe_link.py): an autopilot (a
``sitl-stub`` personality or a real ArduCopter / PX4 SITL) reachable over two MAVLink links,
with its system id, its personality and a way to boot it afresh. The same assertions, with the
real autopilots' literal values (measured on ArduCopter 4.7-dev SITL and PX4 main SIH,
docs/mavlink-facts.md), run against every target: tests/test_stub_probes.py for the stub,
tests/sitl/test_probes.py for the real ones. A probe that passes on the stub and fails on the
autopilot is a stub bug. What a probe measured is kept in ``Target.measured``.
"""

from __future__ import annotations

import functools
import itertools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tests.probe_link import ARDUPILOT, PX4, READY_TIMEOUT_S, WATCH_RATE_HZ, Link, M, Target

__all__ = ["ARDUPILOT", "PROBES", "PX4", "Link", "Target", "probe_names"]

TAKEOFF_TIMEOUT_S = 40.0
SETPOINT_RATE_HZ = 10.0
MISSION_RETRY_S = 2.0  # a mission-protocol request unanswered this long is sent again
NAN = math.nan

# Literal values of the real autopilots (measured, docs/mavlink-facts.md).
AP_STABILIZE, AP_GUIDED, AP_LOITER, AP_BRAKE = 0, 4, 5, 17


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


PX4_POSCTL = px4_mode(3)  # 196608
PX4_OFFBOARD = px4_mode(6)  # 393216
PX4_TAKEOFF = px4_mode(4, 2)  # 33816576
PX4_HOLD = px4_mode(4, 3)  # 50593792 (AUTO.LOITER)
PX4_RTL = px4_mode(4, 5)  # 84148224
PX4_MIS_TAKEOFF_ALT_M = 2.5
AP_GUID_TIMEOUT_S = 3.0
PX4_COM_OF_LOSS_T_S = 1.0


# -- helpers the probes share --------------------------------------------------------------------

def arm_when_ready(t: Target, timeout_s: float = READY_TIMEOUT_S) -> tuple[float, list[tuple[int | None,
                                                                                           list[str]]]]:
    """Retry arming until accepted: (seconds it took, every refusal with its STATUSTEXTs)."""
    t0 = time.monotonic()
    refusals: list[tuple[int | None, list[str]]] = []
    while time.monotonic() - t0 < timeout_s:
        result, texts = t.l1.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if result == M.MAV_RESULT_ACCEPTED:
            return time.monotonic() - t0, refusals
        refusals.append((result, texts))
        time.sleep(1.0)
    raise AssertionError(f"{t.name}: arming still refused after {timeout_s} s: {refusals[-3:]}")


def takeoff_when_ready(t: Target, *params: float, timeout_s: float = READY_TIMEOUT_S
                       ) -> tuple[int | None, list[str]]:
    """NAV_TAKEOFF, armed, retried until accepted (ArduCopter refuses it for a while after it
    first arms, and disarms itself meanwhile): the last answer."""
    t0 = time.monotonic()
    answer: tuple[int | None, list[str]] = (None, [])
    while time.monotonic() - t0 < timeout_s:
        if not t.mode()[1]:
            arm_when_ready(t)
        answer = t.l1.command(M.MAV_CMD_NAV_TAKEOFF, *params)
        if answer[0] == M.MAV_RESULT_ACCEPTED:
            return answer
        time.sleep(1.0)
    return answer


def disarm(t: Target) -> None:
    """Disarm on the ground (landed or never flown)."""
    result, texts = t.l1.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert result == M.MAV_RESULT_ACCEPTED, (result, texts)


def home_amsl_m(t: Target) -> float:
    """Home's altitude above mean sea level (GLOBAL_POSITION_INT alt minus relative_alt)."""
    p = t.position()
    return float(p.alt - p.relative_alt) / 1000.0


def climb_until(t: Target, rel_alt_m: float, timeout_s: float = TAKEOFF_TIMEOUT_S) -> float:
    """Wait until the vehicle is within 0.5 m of ``rel_alt_m`` above home; the time it took."""
    t0 = time.monotonic()
    r = t.l2.wait("GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt / 1000.0 - rel_alt_m) < 0.5,
                  timeout_s)
    assert r is not None, f"{t.name}: not at {rel_alt_m} m: {t.position().relative_alt / 1000.0} m"
    return r.t - t0


def airborne(t: Target, alt_m: float) -> None:
    """Armed and hovering at least ``alt_m`` - 1 m above home (taking off if on the ground)."""
    p = t.position()
    _, armed = t.mode()
    if armed and p.relative_alt / 1000.0 > alt_m - 1.0:
        return
    if t.autopilot == ARDUPILOT:
        assert t.l1.set_mode(ARDUPILOT, AP_GUIDED) == M.MAV_RESULT_ACCEPTED
        result, texts = takeoff_when_ready(t, 0, 0, 0, 0, 0, 0, alt_m)
    else:
        assert t.l1.set_mode(PX4, PX4_HOLD) == M.MAV_RESULT_ACCEPTED  # armable (after a landing)
        arm_when_ready(t)
        result, texts = t.l1.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN,
                                     home_amsl_m(t) + alt_m)
    assert result == M.MAV_RESULT_ACCEPTED, (result, texts)
    climb_until(t, alt_m)


def setpoint_stream(t: Target, vn: float, seconds: float) -> float:
    """Send a velocity setpoint (3527, LOCAL_NED, north ``vn`` m/s) at 10 Hz; the last one's time."""
    last = time.monotonic()
    end = last + seconds
    while time.monotonic() < end:
        t.l1.send(lambda mav: mav.set_position_target_local_ned_send(
            0, t.sysid, t.compid, M.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, vn, 0, 0, 0, 0, 0, 0, 0))
        last = time.monotonic()
        time.sleep(1.0 / SETPOINT_RATE_HZ)
    return last


def speeds(t: Target, t0: float, t1: float) -> list[tuple[float, float]]:
    """(time since t0, horizontal speed m/s) from link 2's GLOBAL_POSITION_INT in [t0, t1)."""
    return [(r.t - t0, math.hypot(r.msg.vx, r.msg.vy) / 100.0)
            for r in t.l2.since(t0, "GLOBAL_POSITION_INT", t1)]


def land(t: Target) -> None:
    """Land and wait for the disarm (leaves the next probe a vehicle on the ground)."""
    nan = NAN if t.autopilot == PX4 else 0.0  # ArduCopter SITL aborts on a NaN (FPE trap)
    result, texts = t.l1.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, nan, nan, nan)
    assert result == M.MAV_RESULT_ACCEPTED, (result, texts)
    r = t.l1.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1
                  and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 60.0)
    assert r is not None, f"{t.name}: still armed 60 s after LAND"


# -- mission protocol ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Wp:
    """One MISSION_ITEM_INT: frame, command, lat/lon degE7, z."""

    frame: int
    command: int
    x: int
    y: int
    z: float


def waypoints(t: Target, n: int) -> list[Wp]:
    """``n`` waypoints 20 m apart north of the vehicle at 10 m above home; ArduCopter's list
    starts with a placeholder home item 0 at 0, 0 (the autopilot keeps its own home there)."""
    p = t.position()
    items = [Wp(M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                p.lat + round((k + 1) * 20.0 / 111_320.0 * 1e7), p.lon, 10.0) for k in range(n)]
    if t.autopilot == ARDUPILOT:
        items.insert(0, Wp(M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0.0))
    return items


def _send_item(t: Target, seq: int, it: Wp, mav: Any) -> None:
    yaw = NAN if t.autopilot == PX4 else 0.0  # ArduCopter SITL aborts on a NaN
    mav.mission_item_int_send(t.sysid, 1, seq, it.frame, it.command, 0, 1, 0, 0, 0, yaw, it.x, it.y,
                              it.z, 0)


def upload(t: Target, items: list[Wp]) -> tuple[int | None, list[int]]:
    """Upload a mission on link 1: (MISSION_ACK type, message id of each request it sent)."""
    link = t.l1
    t0 = time.monotonic()
    link.send(lambda mav: mav.mission_count_send(t.sysid, 1, len(items), 0))
    asked: list[int] = []
    deadline = time.monotonic() + 20.0
    seen = 0
    resend_at = t0 + MISSION_RETRY_S
    while time.monotonic() < deadline:
        recs = link.since(t0)
        if not asked and time.monotonic() > resend_at:  # MISSION_COUNT lost: again
            link.send(lambda mav: mav.mission_count_send(t.sysid, 1, len(items), 0))
            resend_at += MISSION_RETRY_S
        for r in recs[seen:]:
            if r.kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT") and r.msg.mission_type == 0:
                asked.append(r.msg.get_msgId())
                link.send(functools.partial(_send_item, t, int(r.msg.seq), items[r.msg.seq]))
            elif r.kind == "MISSION_ACK" and r.msg.mission_type == 0:
                return int(r.msg.type), asked
        seen = len(recs)
        time.sleep(0.02)
    return None, asked


def _ask_item(sysid: int, seq: int, mav: Any) -> None:
    mav.mission_request_int_send(sysid, 1, seq, 0)


def _is_seq(seq: int, m: Any) -> bool:
    return bool(m.seq == seq)


def download(t: Target) -> list[Any]:
    """Download the mission on link 1: its MISSION_ITEM_INTs (count = len)."""
    link = t.l1
    for _ in range(3):  # retried as ground stations do (a datagram lost, a busy autopilot)
        t0 = time.monotonic()
        link.send(lambda mav: mav.mission_request_list_send(t.sysid, 1, 0))
        r = link.wait("MISSION_COUNT", lambda m: m.mission_type == 0, 2.0, since=t0)
        if r is not None:
            break
    assert r is not None, f"{t.name}: no MISSION_COUNT"
    items = []
    for seq in range(int(r.msg.count)):
        for _ in range(3):
            t1 = time.monotonic()
            link.send(functools.partial(_ask_item, t.sysid, seq))
            it = link.wait("MISSION_ITEM_INT", functools.partial(_is_seq, seq), 2.0, since=t1)
            if it is not None:
                items.append(it.msg)
                break
        else:
            raise AssertionError(f"{t.name}: item {seq} not sent")
    link.send(lambda mav: mav.mission_ack_send(t.sysid, 1, 0, 0))
    return items


def clear_mission(t: Target) -> int | None:
    """MISSION_CLEAR_ALL on link 1: the MISSION_ACK type."""
    for _ in range(3):
        t0 = time.monotonic()
        t.l1.send(lambda mav: mav.mission_clear_all_send(t.sysid, 1, 0))
        r = t.l1.wait("MISSION_ACK", lambda m: m.mission_type == 0, 2.0, since=t0)
        if r is not None:
            return int(r.msg.type)
    return None


def mission_current(t: Target) -> Any:
    """A MISSION_CURRENT asked for on link 1 (REQUEST_MESSAGE)."""
    t0 = time.monotonic()
    result, texts = t.l1.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_MISSION_CURRENT, 0, 0, 0, 0,
                                 0, 0)
    r = t.l1.wait("MISSION_CURRENT", lambda m: True, 3.0, since=t0)
    assert r is not None, f"{t.name}: no MISSION_CURRENT (REQUEST_MESSAGE result {result}, {texts})"
    return r.msg


# -- the probes ------------------------------------------------------------------------------------

def probe_arming_waits_for_position(t: Target) -> None:
    """Arming is refused after boot until the position estimate exists, then accepted."""
    out = t.begin("arming", fresh=True)
    if t.autopilot == ARDUPILOT:
        assert t.l1.set_mode(ARDUPILOT, AP_GUIDED) == M.MAV_RESULT_ACCEPTED  # GUIDED at boot
    _, refusals = arm_when_ready(t)
    out.update(since_boot_s=round(time.monotonic() - t.boot_t, 1), refusals=len(refusals),
               first=refusals[0] if refusals else None)
    assert refusals, f"{t.name}: arming accepted at once, {out['since_boot_s']} s after boot"
    results = {r for r, _ in refusals}
    if t.autopilot == ARDUPILOT:
        assert results == {M.MAV_RESULT_FAILED}, refusals  # 4, with a "PreArm: ..." text
        assert any(x.startswith("Arm: ") for _, texts in refusals for x in texts), refusals
    else:
        assert results == {M.MAV_RESULT_TEMPORARILY_REJECTED}, refusals  # 1, no text
    assert t.mode()[1]
    disarm(t)


def probe_default_streams(t: Target) -> None:
    """What a fresh link 1 gets unasked: ArduCopter HEARTBEAT only; PX4's onboard mix."""
    out = t.begin("default_streams", fresh_streams=True)
    time.sleep(2.0)
    t1 = time.monotonic()
    time.sleep(8.0)
    rates = t.l1.rates(t1, time.monotonic())
    out["rates_hz"] = {str(k): round(v, 1) for k, v in rates.items()}
    steady = {mid for mid, hz in rates.items() if hz >= 0.5}
    if t.autopilot == ARDUPILOT:
        assert steady == {M.MAVLINK_MSG_ID_HEARTBEAT}, rates
        assert 0.7 <= rates[M.MAVLINK_MSG_ID_HEARTBEAT] <= 1.3, rates
    else:
        total = sum(rates.values())
        out["total_hz"] = round(total, 1)
        # PX4 SITL runs in lockstep with its simulator: on a busy two-core machine its clock
        # falls behind the wall clock (measured: 250 of ~400 msg/s, 2.6 Hz asked 4), so the
        # bands are wide (the lower ones at about a third of PX4's rates: a boot on a loaded
        # machine fell below half once); what matters is a hundred frames a second or more,
        # unasked, where ArduCopter sends one HEARTBEAT.
        assert 100.0 <= total <= 500.0, total
        for mid, lo, hi in ((M.MAVLINK_MSG_ID_ATTITUDE, 25.0, 120.0),
                            (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 12.0, 60.0),
                            (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 8.0, 36.0),
                            (M.MAVLINK_MSG_ID_HEARTBEAT, 0.5, 1.3)):
            assert lo <= rates.get(mid, 0.0) <= hi, (mid, rates)


def probe_intervals_per_channel(t: Target) -> None:
    """SET_MESSAGE_INTERVAL on link 1 changes link 1 only."""
    out = t.begin("intervals")
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    for hz in (4.0, 0.0):
        assert t.l1.set_interval(gpi, hz) == M.MAV_RESULT_ACCEPTED
        time.sleep(1.0)
        t0 = time.monotonic()
        time.sleep(5.0)
        r1 = t.l1.rates(t0, time.monotonic()).get(gpi, 0.0)
        r2 = t.l2.rates(t0, time.monotonic()).get(gpi, 0.0)
        out[f"asked_{hz:g}_hz"] = {"link1": round(r1, 2), "link2": round(r2, 2)}
        # Wide bands: PX4's lockstep clock lags the wall clock on a busy machine (2.6 Hz
        # seen for 4 asked); the point is that each link keeps its own rate.
        assert 0.5 * hz - 0.2 <= r1 <= 1.2 * hz + 0.2, (hz, r1)
        assert 0.5 * WATCH_RATE_HZ <= r2 <= 1.2 * WATCH_RATE_HZ, (hz, r2)


def probe_modes(t: Target) -> None:
    """DO_SET_MODE and HEARTBEAT custom_mode: ArduCopter's numbers, PX4's main/sub words."""
    out = t.begin("modes")
    hb = t.l1.heartbeat()
    out["autopilot"] = int(hb.autopilot)
    out["seen"] = {}
    if t.autopilot == ARDUPILOT:
        assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
        words = [AP_GUIDED, AP_LOITER, AP_BRAKE, AP_STABILIZE, AP_GUIDED]
    else:
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4  # 12
        words = [PX4_POSCTL, PX4_HOLD]
    for w in words:
        result = t.l1.set_mode(t.autopilot, w)
        ok = t.wait_mode(w, 3.0)
        out["seen"][str(w)] = [result, ok]
        assert result == M.MAV_RESULT_ACCEPTED and ok, (w, result, t.mode())
    before = t.mode()[0]
    result, texts = t.l1.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99)
    time.sleep(1.0)
    out["unknown_mode"] = [result, texts, t.mode()[0]]
    assert t.mode()[0] == before, out  # no such mode: unchanged
    if t.autopilot == ARDUPILOT:
        assert result == M.MAV_RESULT_FAILED, out  # "No such mode 99"
    else:
        assert result == M.MAV_RESULT_ACCEPTED, out  # commander: "not changed" is not a refusal
        result, texts = t.l1.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
        t1 = time.monotonic()
        time.sleep(2.5)
        out["offboard_without_setpoints"] = [result, texts, sorted(
            {int(r.msg.custom_mode) for r in t.l1.since(t1, "HEARTBEAT") if r.msg.get_srcComponent() == 1})]
        assert t.l1.set_mode(PX4, PX4_HOLD) == M.MAV_RESULT_ACCEPTED
        # Measured only (arm_after): once, after this and a disarmed take-off, PX4 SIH refused
        # every arm (1) for minutes; the probes after this one get a fresh boot.
        out["arm_after"] = t.l1.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, tries=1)
        t.boot()
        # Disarmed, OFFBOARD is entered without a setpoint stream (and kept: no failsafe).
        assert result == M.MAV_RESULT_ACCEPTED and out["offboard_without_setpoints"][2] == [PX4_OFFBOARD], out


def probe_takeoff_params(t: Target) -> None:
    """NAV_TAKEOFF: ArduCopter refuses it disarmed (4) and climbs to param7 above home; PX4
    accepts it disarmed (AUTO.TAKEOFF, no climb), never climbs for ArduPilot's form (0, 0, 20),
    climbs to MIS_TAKEOFF_ALT for NaN and to an AMSL param7 (also in the air)."""
    out = t.begin("takeoff")
    if t.autopilot == ARDUPILOT:
        assert t.l1.set_mode(ARDUPILOT, AP_GUIDED) == M.MAV_RESULT_ACCEPTED
        out["disarmed"] = t.l1.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
        assert out["disarmed"][0] == M.MAV_RESULT_FAILED, out
        # No NaN here: ArduCopter SITL traps floating-point exceptions and aborts on one.
        out["relative_10"] = takeoff_when_ready(t, 0, 0, 0, 0, 0, 0, 10.0)
        assert out["relative_10"][0] == M.MAV_RESULT_ACCEPTED, out
        out["climb_s"] = round(climb_until(t, 10.0), 1)
        return  # left hovering: the next probe flies from here
    out["disarmed"] = t.l1.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    time.sleep(1.0)
    out["disarmed_mode"] = t.mode()
    out["disarmed_alt_m"] = round(t.position().relative_alt / 1000.0, 2)
    # Accepted disarmed: AUTO.TAKEOFF, still disarmed, on the ground.
    assert out["disarmed"][0] == M.MAV_RESULT_ACCEPTED, out
    assert out["disarmed_mode"] == (PX4_TAKEOFF, False) and out["disarmed_alt_m"] < 0.5, out
    assert t.l1.set_mode(PX4, PX4_HOLD) == M.MAV_RESULT_ACCEPTED
    arm_when_ready(t)
    out["ardupilot_form"] = t.l1.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20.0)
    time.sleep(5.0)
    out["ardupilot_form_alt_m"] = round(t.position().relative_alt / 1000.0, 2)
    out["ardupilot_form_mode"] = t.mode()
    assert out["ardupilot_form"][0] == M.MAV_RESULT_ACCEPTED, out
    assert out["ardupilot_form_alt_m"] < 1.0, out  # on the ground (the estimate wanders ~0.5 m)
    if not t.mode()[1]:
        arm_when_ready(t)
    out["nan"] = t.l1.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    assert out["nan"][0] == M.MAV_RESULT_ACCEPTED, out
    out["takeoff_mode_seen"] = t.wait_mode(PX4_TAKEOFF, 3.0)
    out["climb_s"] = round(climb_until(t, PX4_MIS_TAKEOFF_ALT_M), 1)
    out["hold_after"] = t.wait_mode(PX4_HOLD, 10.0)
    assert out["takeoff_mode_seen"] and out["hold_after"], out
    amsl = home_amsl_m(t) + 8.0
    out["amsl_8"] = t.l1.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, amsl)
    assert out["amsl_8"][0] == M.MAV_RESULT_ACCEPTED, out
    out["climb_8_s"] = round(climb_until(t, 8.0), 1)  # left hovering for the next probe


def probe_setpoints_stop(t: Target) -> None:
    """Setpoints stop: ArduCopter holds the velocity GUID_TIMEOUT 3 s, then brakes; PX4 leaves
    OFFBOARD after COM_OF_LOSS_T 1 s."""
    out = t.begin("setpoints_stop")
    airborne(t, 10.0 if t.autopilot == ARDUPILOT else 5.0)
    if t.autopilot == ARDUPILOT:
        assert t.l1.set_mode(ARDUPILOT, AP_GUIDED) == M.MAV_RESULT_ACCEPTED
        last = setpoint_stream(t, 3.0, 5.0)
        time.sleep(9.0)
        sp = speeds(t, last, time.monotonic())
        held = [s for dt, s in sp if dt <= AP_GUID_TIMEOUT_S - 0.5]
        moving_until = max((dt for dt, s in sp if s >= 2.0), default=0.0)
        stopped_at = min((dt for dt, s in sp if dt > moving_until and s < 0.3), default=math.inf)
        out.update(moving_until_s=round(moving_until, 1), stopped_at_s=round(stopped_at, 1),
                   least_held_mps=round(min(held), 2) if held else None)
        assert held and min(held) >= 2.5, out  # still 3 m/s for GUID_TIMEOUT
        assert 2.5 <= moving_until <= 4.5 and stopped_at <= 8.0, out
        land(t)
        return
    t0 = time.monotonic()
    setpoint_stream(t, 0.0, 1.5)
    worker = threading.Thread(target=setpoint_stream, args=(t, 2.0, 5.0), daemon=True)
    worker.start()
    result = t.l1.set_mode(PX4, PX4_OFFBOARD)
    out["offboard"] = result
    assert result == M.MAV_RESULT_ACCEPTED and t.wait_mode(PX4_OFFBOARD, 3.0), (result, t.mode())
    worker.join()
    last = time.monotonic()
    r = t.l1.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode != PX4_OFFBOARD,
                  10.0, since=last)
    assert r is not None, f"{t.name}: still OFFBOARD 10 s after the last setpoint"
    out["left_after_s"] = round(r.t - last, 2)
    out["then_mode"] = int(r.msg.custom_mode)
    time.sleep(8.0)
    out["modes_after"] = sorted({int(x.msg.custom_mode) for x in t.l1.since(last, "HEARTBEAT")
                                 if x.msg.get_srcComponent() == 1})
    out["texts"] = t.l1.texts(t0)
    # COM_OF_LOSS_T, seen through 1 Hz heartbeats (measured 1.1-2.5 s on a busy machine)
    assert r.t - last <= PX4_COM_OF_LOSS_T_S + 2.0, out
    assert out["then_mode"] == PX4_RTL, out  # COM_OBL_RC_ACT's default, no RC: Return
    land(t)


def probe_mission_current_total(t: Target) -> None:
    """MISSION_CURRENT's total: ArduCopter leaves out home (4 items, total 3); PX4: the count."""
    out = t.begin("mission_current")
    assert clear_mission(t) == M.MAV_MISSION_ACCEPTED
    empty = mission_current(t)
    out["empty"] = {"seq": int(empty.seq), "total": int(empty.total),
                    "count": len(download(t))}
    result, _ = upload(t, waypoints(t, 3))
    assert result == M.MAV_MISSION_ACCEPTED, result
    items = download(t)
    mc = mission_current(t)
    out["three"] = {"count": len(items), "total": int(mc.total), "seq": int(mc.seq)}
    if t.autopilot == ARDUPILOT:
        assert out["three"]["count"] == 4 and out["three"]["total"] == 3, out
    else:
        assert out["three"]["count"] == 3 and out["three"]["total"] == 3, out
    # Cleared: nothing to download (not even ArduCopter's home); the total ArduCopter 0,
    # PX4 UINT16_MAX ("no mission").
    assert out["empty"]["count"] == 0, out
    assert out["empty"]["total"] == (0 if t.autopilot == ARDUPILOT else 0xFFFF), out


def probe_mission_request_type(t: Target) -> None:
    """Which request an autopilot sends for each item of an upload (ArduPilot 40 or 51?)."""
    out = t.begin("mission_request")
    result, asked = upload(t, waypoints(t, 3))
    out.update(result=result, asked=asked)
    assert result == M.MAV_MISSION_ACCEPTED, out
    expect = M.MAVLINK_MSG_ID_MISSION_REQUEST if t.autopilot == ARDUPILOT \
        else M.MAVLINK_MSG_ID_MISSION_REQUEST_INT
    assert asked and set(asked) == {expect}, out


def home_position(t: Target) -> Any:
    """HOME_POSITION asked for on link 1 (REQUEST_MESSAGE 242)."""
    deadline = time.monotonic() + READY_TIMEOUT_S  # there is none before the position estimate
    while True:
        t0 = time.monotonic()
        result, texts = t.l1.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0,
                                     0, 0, 0, 0)
        r = t.l1.wait("HOME_POSITION", lambda m: True, 3.0, since=t0)
        if r is not None:
            return r.msg
        assert time.monotonic() < deadline, \
            f"{t.name}: no HOME_POSITION (REQUEST_MESSAGE result {result}, {texts})"


def probe_home_item(t: Target) -> None:
    """ArduCopter's downloaded item 0 is home (whatever was uploaded there); PX4 has no home item."""
    out = t.begin("home_item")
    home = home_position(t)
    sent = waypoints(t, 3)
    result, _ = upload(t, sent)
    assert result == M.MAV_MISSION_ACCEPTED, result
    items = download(t)
    first = items[0]
    out["item0"] = {"frame": int(first.frame), "command": int(first.command), "x": int(first.x),
                    "y": int(first.y), "z": round(float(first.z), 2)}
    out["home"] = {"lat": int(home.latitude), "lon": int(home.longitude),
                   "alt_m": home.altitude / 1000.0}
    out["count"] = len(items)
    if t.autopilot == ARDUPILOT:
        # Uploaded as 0, 0: downloaded as HOME_POSITION, AMSL, in MAV_FRAME_GLOBAL.
        assert first.command == M.MAV_CMD_NAV_WAYPOINT and first.frame == M.MAV_FRAME_GLOBAL, out
        assert abs(first.x - home.latitude) <= 20 and abs(first.y - home.longitude) <= 20, out
        assert abs(first.z - home.altitude / 1000.0) < 0.5, out
        assert len(items) == 4, out
    else:
        assert (first.x, first.y) == (sent[0].x, sent[0].y), out  # the first waypoint
        assert len(items) == 3, out


def _adsb_window(link: Link, seconds: float) -> dict[str, float]:
    """ADSB_VEHICLE on ``link`` over a window: messages/s, aircraft, median s between one
    aircraft's reports."""
    a = time.monotonic()
    time.sleep(seconds)
    recs = link.since(a, "ADSB_VEHICLE", time.monotonic())
    by: dict[int, list[float]] = {}
    for r in recs:
        by.setdefault(int(r.msg.ICAO_address), []).append(r.t)
    gaps = sorted(b - a for ts in by.values() for a, b in itertools.pairwise(ts))
    return {"msgs_per_s": round(len(recs) / seconds, 2), "aircraft": len(by),
            "median_gap_s": round(gaps[len(gaps) // 2], 2) if gaps else math.inf}


def probe_adsb_only_when_asked(t: Target) -> None:
    """ArduCopter sends ADSB_VEHICLE on a link only after that link asked for message 246; then
    one aircraft per message at the asked rate, each aircraft at most once a second."""
    out = t.begin("adsb")
    assert t.autopilot == ARDUPILOT and t.traffic > 0
    adsb = M.MAVLINK_MSG_ID_ADSB_VEHICLE
    t0 = time.monotonic()
    assert t.l2.set_interval(adsb, 10.0) == M.MAV_RESULT_ACCEPTED
    first = t.l2.wait("ADSB_VEHICLE", lambda m: True, 40.0, since=t0)
    assert first is not None, f"{t.name}: no ADSB_VEHICLE on the link that asked"
    out["first_after_s"] = round(first.t - t0, 1)
    out["link2_10hz"] = _adsb_window(t.l2, 6.0)
    out["unasked_link1"] = len(t.l1.since(t0, "ADSB_VEHICLE"))
    assert t.l1.set_interval(adsb, 10.0) == M.MAV_RESULT_ACCEPTED
    time.sleep(1.0)
    out["link1_10hz"] = fast = _adsb_window(t.l1, 6.0)
    assert t.l1.set_interval(adsb, 1.0) == M.MAV_RESULT_ACCEPTED
    time.sleep(2.0)
    out["link1_1hz"] = slow = _adsb_window(t.l1, 8.0)
    assert t.l1.set_interval(adsb, 0.0) == M.MAV_RESULT_ACCEPTED
    assert out["unasked_link1"] == 0, out
    # Asked faster than there are aircraft: every aircraft about once a second.
    assert fast["aircraft"] >= 2 and 0.8 <= fast["median_gap_s"] <= 1.5, out
    assert fast["msgs_per_s"] <= 10.5, out
    # Asked at 1 Hz with several aircraft: one message a second, the list takes longer.
    assert 0.7 <= slow["msgs_per_s"] <= 1.3 and slow["median_gap_s"] >= 1.8, out


PROBES: dict[str, Callable[[Target], None]] = {
    "arming": probe_arming_waits_for_position,
    "default_streams": probe_default_streams,
    "intervals": probe_intervals_per_channel,
    "modes": probe_modes,
    "takeoff": probe_takeoff_params,
    "setpoints_stop": probe_setpoints_stop,
    "mission_current": probe_mission_current_total,
    "mission_request": probe_mission_request_type,
    "home_item": probe_home_item,
    "adsb": probe_adsb_only_when_asked,
}
# Which probes apply to which autopilot (ADS-B: ArduCopter only).
APPLIES: dict[str, frozenset[str]] = {name: frozenset({ARDUPILOT, PX4}) for name in PROBES}
APPLIES["adsb"] = frozenset({ARDUPILOT})


def probe_names(autopilot: str) -> list[str]:
    """The probes that apply to ``autopilot``, in the order they run."""
    return [n for n in PROBES if autopilot in APPLIES[n]]

