"""Sans-IO fleet state: every vehicle's facts as per-slot arrays, shared ENU frame, travelled distance.

One vehicle's own state machine (link state, stream rates, take-off) is companion.vehicle;
its names stay importable from here.

Events from ``companion.mavlink`` go in with the time they arrived (seconds, monotonic, from
the caller); planner-ready numpy arrays in local ENU come out. Commands the fleet wants sent
(message intervals, take-off steps, arrival actions) are returned by ``poll``.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from companion import mavlink as mc
from companion.config import Config, DaemonConfig, GeoPoint, RoutePoint, link_key
from companion.geodesy import EnuFrame, ned_to_enu
from companion.mission.route import RouteTable, resolve_route
from companion.takeoff import AutoTakeoff, Command
from companion.vehicle import PX4_QUIET_IDS, LinkState, Note, Outgoing, Streams, Vehicle

log = logging.getLogger(__name__)

__all__ = ["PX4_QUIET_IDS", "Fleet", "FleetSnapshot", "LinkState", "Note", "Outgoing", "Snapshot",
           "Streams", "Vehicle", "dead_reckon", "link_states"]

FloatArray = NDArray[np.float64]

ARRIVAL_RETRY_S = 1.0  # LAND / RTL resent until a COMMAND_ACK
MAX_PLAUSIBLE_SPEED_MPS = 60.0  # a larger apparent speed between fixes is a jump, not travel
JUMP_SLACK_M = 2.0  # GPS noise allowance on top of that
# A vehicle we stopped commanding stops by itself: ArduCopter holds a velocity target for
# GUID_TIMEOUT (3 s) then brakes (~2.6 s from 5 m/s, measured), PX4 fails over after 1 s.
# Its danger radius grows for this long at stale_radius_growth_mps, then stops growing.
STALE_GROWTH_STOP_S = 6.0
# A vehicle we no longer hear keeps flying its last velocity target until the autopilot's
# own timeout, then brakes at about this deceleration: its last known position is
# dead-reckoned the same way. The timeout by the autopilot of its last HEARTBEAT: ArduCopter
# GUID_TIMEOUT (3 s), PX4 COM_OF_LOSS_T (1 s) and then its failsafe (position hold by
# default; mavlink-facts.md).
DEAD_RECKON_HOLD_S = 3.0
PX4_DEAD_RECKON_HOLD_S = 1.0
DEAD_RECKON_DECEL_MPS2 = 2.5
# A vehicle whose last fix is older than this (3.5 ticks at 10 Hz) is on a link that loses
# frames: a setpoint sent now may be the last it hears, so the planner's safety filter keeps
# room for the autopilot flying it on for its hold time (FleetInput.hold_s).
LOSSY_FIX_AGE_S = 0.35
TRAVELLED_FILE = "travelled.json"


_STATES = list(LinkState)  # code -> state: the fleet keeps each vehicle's state as its index
_CONNECTING, _HEALTHY, _STALE, _LOST = (_STATES.index(s) for s in LinkState)
# Why a state was entered (the detail of its link note), by code from link_states.
_WHY_KEEP, _WHY_NO_POSITION, _WHY_POSITION_OLD, _WHY_NO_HEARTBEAT, _WHY_FRESH = range(5)


def link_states(cur: NDArray[np.int8], have_data: NDArray[np.bool_], pos_age: FloatArray,
                hb_age: FloatArray, d: DaemonConfig) -> tuple[NDArray[np.int8], NDArray[np.int8]]:
    """Each vehicle's link state (codes) from its data ages, and why (a _WHY_ code).

    ``have_data``: both a HEARTBEAT and a position were ever received. Before that a vehicle
    stays CONNECTING, unless it had data once and its position is now lost.
    """
    lost = pos_age >= d.position_lost_s
    stale_pos = pos_age >= d.position_stale_s
    stale_hb = hb_age >= d.heartbeat_timeout_s
    # Nested np.where rather than np.select: the same choice at a fraction of the cost.
    new = np.where(lost, _LOST, np.where(stale_pos | stale_hb, _STALE, _HEALTHY)).astype(np.int8)
    why = np.where(lost, _WHY_NO_POSITION, np.where(
        stale_pos, _WHY_POSITION_OLD, np.where(stale_hb, _WHY_NO_HEARTBEAT, _WHY_FRESH)),
    ).astype(np.int8)
    early = ~have_data & ~(lost & (cur != _CONNECTING))
    new[early] = cur[early]
    why[early] = _WHY_KEEP
    return new, why


def dead_reckon(pos: FloatArray, vel: FloatArray, age: FloatArray,
                hold_s: FloatArray | float = DEAD_RECKON_HOLD_S) -> tuple[FloatArray, FloatArray]:
    """Where vehicles silent for ``age`` s are now: last velocity held ``hold_s``, then braking."""
    hold = np.minimum(age, hold_s)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    t_stop = speed / DEAD_RECKON_DECEL_MPS2
    tb = np.clip(age - hold_s, 0.0, t_stop)
    # Distance while braking linearly from v over tb: v tb - a tb^2 / 2, along the velocity.
    frac = np.where(t_stop > 0.0, tb - 0.5 * DEAD_RECKON_DECEL_MPS2 * tb * tb / np.maximum(speed, 1e-9),
                    0.0)
    shift = vel * (hold + frac)[:, None]
    shift[:, 2] = 0.0  # altitude: the autopilot holds it
    left = np.clip(1.0 - tb / np.maximum(t_stop, 1e-9), 0.0, 1.0)
    v_now = vel * np.where(age > hold_s, left, 1.0)[:, None]
    return pos + shift, v_now


class Fleet:
    """All configured vehicles; telemetry in, planner arrays (ENU) and commands out."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.d = cfg.daemon
        self.streams = Streams.of(cfg)
        self.frame: EnuFrame | None = EnuFrame(cfg.origin) if cfg.origin is not None else None
        self.vehicles: dict[int, Vehicle] = {}  # by vehicle id
        self.by_slot: list[Vehicle] = []  # config order: row s of every per-slot array
        self.by_link: dict[tuple[str, int], Vehicle] = {}  # by (link_key, system id)
        self._by_sysid: dict[int, list[Vehicle]] = {}
        n = len(cfg.vehicles)
        self._geo = np.zeros((n, 3))  # lat deg, lon deg, alt m (MSL): converted per tick
        self._vel_ned = np.zeros((n, 3))
        self._last_enu = np.full((n, 3), np.nan)
        self._last_fix_t = np.full(n, -np.inf)
        self._last_speed = np.zeros(n)  # horizontal ground speed reported with the last fix
        self._counted_fixes = np.zeros(n, dtype=np.int64)
        # Per slot, written only in handle() and update(): the tick reads arrays, not objects.
        self._pos_t = np.full(n, -np.inf)
        self._hb_t = np.full(n, -np.inf)
        self._fixes = np.zeros(n, dtype=np.int64)
        self._has_pos = np.zeros(n, dtype=bool)
        self._has_hb = np.zeros(n, dtype=bool)
        self._accepts = np.zeros(n, dtype=bool)  # latest HEARTBEAT: armed in GUIDED / OFFBOARD
        self._hold_s = np.full(n, DEAD_RECKON_HOLD_S)  # its autopilot's setpoint timeout
        self._state = np.full(n, _CONNECTING, dtype=np.int8)
        self._vid = np.array(cfg.vehicle_ids(), dtype=np.int64)
        self._hdg = np.full(n, np.nan)  # heading of the last fix (rad), NaN: not reported
        # From each vehicle's config (set again on reload): system / component id, release.
        self.sysid = np.zeros(n, dtype=np.int64)
        self.compid = np.zeros(n, dtype=np.int64)
        self.depart_after_s = np.zeros(n)
        # Per slot, kept by each AutoTakeoff's state changes: still taking off / PX4 stream.
        self.takeoff_busy = np.zeros(n, dtype=bool)
        self.takeoff_stream = np.zeros(n, dtype=bool)
        self.travelled = np.zeros(n)
        self.goals = np.zeros((n, 3))
        self.routes = RouteTable(self.goals)  # each vehicle's route; writes the goal rows
        self.hold_here = np.zeros(n, dtype=bool)  # no target yet: hold at the first fix
        self.stop_on_arrival = np.zeros(n, dtype=bool)  # arrival hands over (LAND / RTL)
        self.unknown_systems: set[tuple[str, int]] = set()  # (link, sysid) already noted
        self.rejected: Counter[str] = Counter()  # events refused here, by reason (STATUS=)
        self.routed: Counter[str] = Counter()  # other stations' frames routed to us (not refused)
        self.notes: list[Note] = []
        for i, (vc, vid) in enumerate(zip(cfg.vehicles, cfg.vehicle_ids(), strict=True)):
            v = Vehicle(vc, i, vid, link_key(vc.link))
            if self.d.auto_takeoff:
                v.takeoff = AutoTakeoff(vc.system_id, self.d.takeoff_alt_m,
                                        on_state=self._takeoff_watcher(i))
            self.vehicles[vid] = v
            self.by_slot.append(v)
            self.by_link[(v.link, vc.system_id)] = v
            self._by_sysid.setdefault(vc.system_id, []).append(v)
        self._unique_sysids = all(len(vs) == 1 for vs in self._by_sysid.values())
        self._vehicle_arrays()
        if self.frame is not None:
            self._resolve_goals()

    # Config

    def _resolve_goals(self) -> None:
        """Every vehicle's configured route (its goal as one point); mission vehicles keep theirs."""
        assert self.frame is not None
        tol = self.cfg.planner.arrival_tolerance_m
        for v in self.vehicles.values():
            s = v.slot
            if v.cfg.mission == "autopilot" and self.routes.routes[s] is not None \
                    and self.routes.routes[s].source == "autopilot":  # type: ignore[union-attr]
                continue  # a reload downloads it again (never leaving it without a target)
            if not v.cfg.goal_given:
                self.goals[s] = np.nan
                self.hold_here[s] = True
                continue
            self.routes.assign(s, resolve_route(v.cfg.route_points(), self.frame, tol,
                                                "config"), 0.0)
        self.routes.notes.clear()  # the configured routes are in the meta record

    def set_route(self, v: Vehicle, points: tuple[RoutePoint, ...], source: str,
                  now: float) -> None:
        """Fly ``points`` from the first (a mission, a route or goto command); fly again."""
        assert self.frame is not None
        route = resolve_route(points, self.frame, self.cfg.planner.arrival_tolerance_m, source)
        self.hold_here[v.slot] = False
        self.routes.assign(v.slot, route, now)
        self._fly_again(v)

    def _fly_again(self, v: Vehicle) -> None:
        v.arrived = False
        v.arrival_acked = False
        v.on_arrival = ""
        self.stop_on_arrival[v.slot] = self.d.on_arrival != "hold"

    def fixes(self) -> tuple[NDArray[np.bool_], FloatArray, FloatArray]:
        """Copies per slot: has a fix, its (lat deg, lon deg, alt m MSL), its velocity NED m/s."""
        return self._has_pos.copy(), self._geo.copy(), self._vel_ned.copy()

    def stopping_point(self, v: Vehicle, decel_mps2: float, lag_s: float) -> FloatArray | None:
        """Where the vehicle stops from its last fix: ``lag_s`` at its speed (the autopilot's
        response), then braking at ``decel_mps2`` (None: no fix yet).

        A hold there is flown straight to a stop, not overshot and flown back to.
        """
        p = self._last_enu[v.slot]
        if np.isnan(p).any():
            return None
        vel = ned_to_enu(self._vel_ned[v.slot][None, :])[0]
        vel[2] = 0.0
        speed = float(np.hypot(vel[0], vel[1]))
        out: FloatArray = p + vel * (lag_s + speed / (2.0 * decel_mps2))
        return out

    def _route_notes(self) -> None:
        """Route events as notes; a last point that says LAND or RTL hands the vehicle over."""
        for rn in self.routes.notes:
            v = self.by_slot[rn.slot]
            self.notes.append(Note(v.vid, rn.event, rn.detail))
            if rn.event == "route_done" and self.routes.action(rn.slot) != "waypoint":
                v.on_arrival = self.routes.action(rn.slot)
                v.arrived = True
                self.stop_on_arrival[rn.slot] = True
                self.notes.append(Note(v.vid, "arrived", f"handed over: {v.on_arrival}"))
        self.routes.notes.clear()

    def _vehicle_arrays(self) -> None:
        for v in self.by_slot:
            self.sysid[v.slot] = v.cfg.system_id
            self.compid[v.slot] = v.cfg.component_id
            self.depart_after_s[v.slot] = v.cfg.depart_after_s
            self.stop_on_arrival[v.slot] = (v.on_arrival or self.d.on_arrival) != "hold"

    def reconfigure(self, cfg: Config) -> None:
        """Take new goals and daemon settings (SIGHUP); vehicles and links stay as they are."""
        self.cfg, self.d = cfg, cfg.daemon
        streams, self.streams = self.streams, Streams.of(cfg)
        if streams != self.streams:
            for each in self.by_slot:
                each.interval_acked, each.interval_step = False, 0  # ask for the new rates
        for vc in cfg.vehicles:
            v = self.by_link.get((link_key(vc.link), vc.system_id))
            if v is not None:
                v.cfg = vc
                if v.arrived and v.cfg.mission != "autopilot":
                    self._fly_again(v)  # a new goal: fly again
        self._vehicle_arrays()
        if self.frame is not None:
            self._resolve_goals()

    def set_origin(self, origin: GeoPoint) -> None:
        """Fix the shared ENU origin (the first fix seen when the config gives none)."""
        self.frame = EnuFrame(origin)
        self.notes.append(Note(None, "origin",
                               f"{origin.lat_deg:.7f} {origin.lon_deg:.7f} {origin.alt_m:.2f}"))
        self._resolve_goals()

    # Telemetry

    def find(self, link: str | None, sysid: int) -> Vehicle | None:
        """The vehicle ``sysid`` on ``link`` (link_key form); link None: the only one with it."""
        if link is not None:
            return self.by_link.get((link, sysid))
        vs = self._by_sysid.get(sysid)
        return vs[0] if vs is not None and len(vs) == 1 else None

    def label(self, vid: int | None) -> str:
        """How logs name a vehicle: ``sysid N`` (plus ``on LINK`` when N repeats in the fleet)."""
        if vid is None:
            return "fleet"
        v = self.vehicles.get(vid)
        if v is None:
            return f"vehicle {vid}"
        return f"sysid {v.sysid}" if self._unique_sysids else f"sysid {v.sysid} on {v.link}"

    def handle(self, ev: mc.Event, now: float, link: str | None = None) -> None:
        """Apply one event received at ``now`` on ``link`` (link_key form; see ``find``)."""
        v = self.find(link, ev.sysid)
        if v is None:
            if isinstance(ev, mc.Heartbeat) and not ev.is_autopilot:
                # A ground station or another companion on the autopilot's other links: ArduPilot
                # and PX4 route HEARTBEATs to every link (measured on both SITLs, ~1 Hz per
                # station). Normal on a MAVLink network: counted, not refused.
                self.routed["heartbeat"] += 1
                return
            self.rejected["unknown_sysid"] += 1
            who = (link or "", ev.sysid)
            if who not in self.unknown_systems and isinstance(ev, mc.Heartbeat) \
                    and ev.is_autopilot:
                self.unknown_systems.add(who)
                where = f" on {link}" if link else ""
                self.notes.append(Note(None, "reject",
                                       f"system id {ev.sysid}{where} not in the config"))
            return
        if ev.compid != v.compid:
            return  # a camera or gimbal of that system, or our own echo
        if isinstance(ev, mc.GlobalPosition):
            verdict = v.boot.judge(ev.time_boot_ms, now, v.hb_t)
            if verdict != "old":
                v.hb_confirm.position(ev.time_boot_ms)  # the vehicle's clock (companion.replay)
            if verdict in ("old", "candidate"):  # reordered, duplicated, replayed; a new boot
                self.rejected["position_out_of_order"] += 1
                return
            if verdict == "reboot":
                v.on_reboot(now)
            if self.frame is None:
                self.set_origin(GeoPoint(ev.lat_deg, ev.lon_deg, ev.alt_m))
            v.pos, v.pos_t = ev, now
            v.fixes += 1
            s = v.slot
            self._geo[s] = (ev.lat_deg, ev.lon_deg, ev.alt_m)
            self._vel_ned[s] = ev.vel_ned_mps
            self._pos_t[s] = now
            self._hdg[s] = np.nan if ev.hdg_rad is None else ev.hdg_rad
            self._fixes[s] = v.fixes
            self._has_pos[s] = True
        elif isinstance(ev, mc.Heartbeat):
            if ev.is_autopilot:
                if not v.hb_confirm.see(ev.custom_mode, ev.armed, now):
                    return  # a changed mode or armed state, not yet confirmed (replay.py)
                v.on_heartbeat(ev, now)
                self._hb_t[v.slot] = now
                self._has_hb[v.slot] = True
                self._accepts[v.slot] = ev.accepts_setpoints
                self._hold_s[v.slot] = PX4_DEAD_RECKON_HOLD_S \
                    if ev.autopilot == mc.MAV_AUTOPILOT_PX4 else DEAD_RECKON_HOLD_S
        elif isinstance(ev, mc.CommandAck):
            if ev.target_system not in (0, mc.DAEMON_SYSTEM_ID):
                return  # an answer to somebody else's command
            # A change we asked for and the autopilot accepted is believed at once (replay.py);
            # only for a command outstanding, so a replayed old ACK opens nothing.
            taking_off = v.takeoff is not None and v.takeoff.in_progress
            if ev.result == mc.MavResult.ACCEPTED and taking_off:
                if ev.command == mc.MAV_CMD_COMPONENT_ARM_DISARM:
                    v.hb_confirm.expect(now, armed=True)
                elif ev.command in (mc.MAV_CMD_DO_SET_MODE, mc.MAV_CMD_NAV_TAKEOFF):
                    v.hb_confirm.expect(now, mode=True)
            elif ev.result == mc.MavResult.ACCEPTED and v.arrived and not v.arrival_acked \
                    and ev.command in (mc.MAV_CMD_NAV_LAND, mc.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                v.hb_confirm.expect(now, mode=True)
            if ev.command == mc.MAV_CMD_SET_MESSAGE_INTERVAL and not v.interval_acked:
                v.on_interval_ack(ev.result, self.streams)
            elif ev.command in (mc.MAV_CMD_NAV_LAND, mc.MAV_CMD_NAV_RETURN_TO_LAUNCH) \
                    and ev.result == mc.MavResult.ACCEPTED:
                v.arrival_acked = True
            if v.takeoff is not None:
                v.takeoff.on_ack(ev)
        elif isinstance(ev, mc.StatusText):
            v.notes.append(Note(v.vid, "statustext", ev.text))

    # Tick

    def update(self, now: float) -> None:
        """Advance every vehicle's link state to ``now`` (only the ones that change are touched)."""
        new, why = link_states(self._state, self._has_pos & self._has_hb, now - self._pos_t,
                               now - self._hb_t, self.d)
        for s in np.flatnonzero(new != self._state).tolist():
            pos_age, hb_age = now - self._pos_t[s], now - self._hb_t[s]
            text = {_WHY_NO_POSITION: f"no position for {pos_age:.1f} s",
                    _WHY_POSITION_OLD: f"position {pos_age:.1f} s old",
                    _WHY_NO_HEARTBEAT: f"no heartbeat for {hb_age:.1f} s",
                    _WHY_FRESH: "heartbeat and position fresh"}[int(why[s])]
            self.by_slot[s].transition(_STATES[new[s]], now, text)
            self._state[s] = new[s]

    def poll(self, now: float) -> list[Outgoing]:
        """Commands due now, for every vehicle."""
        out: list[Outgoing] = []
        for v in self.vehicles.values():
            # Most vehicles, most ticks: interval acknowledged, take-off over and its notes
            # drained, no arrival action pending: nothing to ask for and nothing to step.
            t = v.takeoff
            action = v.on_arrival or self.d.on_arrival
            hold = action == "hold"
            if v.interval_acked and (t is None or not (t.in_progress or t.notes)) \
                    and (hold or not v.arrived or v.arrival_acked):
                continue
            out += [Outgoing(v.vid, v.sysid, v.compid, c)
                    for c in v.poll(now, self.streams)]
            if v.arrived and not v.arrival_acked and now >= v.arrival_next_s \
                    and v.state is LinkState.HEALTHY and not hold:
                v.arrival_next_s = now + ARRIVAL_RETRY_S
                cmd = mc.MAV_CMD_NAV_LAND if action == "land" \
                    else mc.MAV_CMD_NAV_RETURN_TO_LAUNCH
                out.append(Outgoing(v.vid, v.sysid, v.compid, Command(cmd)))
        return out

    def _takeoff_watcher(self, slot: int) -> Callable[[AutoTakeoff], None]:
        def seen(t: AutoTakeoff) -> None:
            self.takeoff_busy[slot] = t.in_progress
            self.takeoff_stream[slot] = t.wants_stream
        return seen

    def headings(self, slots: NDArray[np.int64]) -> FloatArray:
        """Heading of each slot's last fix (rad, NED: 0 north, clockwise); NaN where none."""
        return self._hdg[slots]

    def heard(self) -> int:
        """How many vehicles have sent a position."""
        return int(np.count_nonzero(self._has_pos))

    def drain_notes(self) -> list[Note]:
        """Every note since the last call (fleet's and vehicles'), oldest first."""
        if self.routes.notes:
            self._route_notes()
        notes, self.notes = self.notes, []
        for v in self.vehicles.values():
            if v.notes:
                notes += v.notes
                v.notes = []
        return notes

    def snapshot(self, now: float) -> Snapshot:
        """Planner arrays (ENU) for every vehicle with a position, at ``now``."""
        slots = np.flatnonzero(self._has_pos)
        vs = list(self.by_slot) if slots.shape[0] == len(self.by_slot) \
            else [self.by_slot[s] for s in slots.tolist()]
        ids = self._vid[slots]
        if self.frame is None or not vs:
            z = np.zeros((0, 3))
            return Snapshot(ids, z, z.copy(), z.copy(), np.zeros(0), np.zeros(0, bool),
                            np.zeros(0), [], slots, np.zeros(0, bool), np.zeros(0),
                            np.zeros(0, bool), np.zeros(0))
        g = self._geo[slots]
        pos = self.frame.from_geodetic(g[:, 0], g[:, 1], g[:, 2])
        vel = ned_to_enu(self._vel_ned[slots])
        age = now - self._pos_t[slots]
        self._accumulate(slots, pos, vel)
        healthy = self._state[slots] == _HEALTHY
        ctrl = healthy & self._accepts[slots]
        if self.d.auto_takeoff:  # Vehicle.controllable: not while its take-off runs
            ctrl &= ~self.takeoff_busy[slots]
        extra = np.where(healthy, 0.0, self.d.stale_radius_growth_mps
                         * np.minimum(age, STALE_GROWTH_STOP_S))
        brake = np.zeros_like(healthy)
        if not healthy.all():
            pos, vel = dead_reckon(pos, vel, np.where(healthy, 0.0, age), self._hold_s[slots])
            brake = self._brakes(slots, healthy, now)
        hold = np.where(age > LOSSY_FIX_AGE_S, self._hold_s[slots], 0.0)
        if self.hold_here[slots].any():  # no target yet: where it is (kept from when it flies)
            here = self.hold_here[slots]
            self.goals[slots[here]] = pos[here]
            self.hold_here[slots[here & ctrl]] = False
        self.routes.step(slots, pos, now)
        if self.routes.notes:
            self._route_notes()
        return Snapshot(ids, pos, vel, self.goals[slots].copy(), self.travelled[slots].copy(),
                        ctrl, extra, vs, slots, healthy, age, brake, hold)

    def status_snapshot(self, now: float) -> FleetSnapshot:
        """Copies of every configured vehicle's state at ``now`` for the status surfaces (rows
        in slot order, NaN where not known); reads, never writes."""
        n = len(self.by_slot)
        has, geo_all, vel_ned = self.fixes()
        pos = np.full((n, 3), np.nan)
        if self.frame is not None and has.any():
            g = geo_all[has]
            pos[has] = self.frame.from_geodetic(g[:, 0], g[:, 1], g[:, 2])
        vs = self.by_slot
        rt = self.routes
        legs = [f"paused {rt.leg_text(v.slot)}" if rt.paused(v.slot) else str(rt.leg_text(v.slot))
                for v in vs]
        routes = []
        for v in vs:
            r = rt.routes[v.slot]
            if r is not None and r.legs > 1:
                routes.append((v.vid, r.points.copy(), int(rt.leg[v.slot])))
        return FleetSnapshot(
            t_s=now, ids=self._vid.copy(), sysids=self.sysid.copy(), names=[v.cfg.name for v in vs],
            links=[v.link for v in vs], states=[_STATES[c].value for c in self._state.tolist()],
            modes=[v.mode for v in vs], armed=[v.armed for v in vs],
            arrived=[v.arrived for v in vs], has_pos=has, pos=pos,
            vel=np.where(has[:, None], ned_to_enu(vel_ned), np.nan),
            geo=np.where(has[:, None], geo_all, np.nan), goals=self.goals.copy(),
            age_s=np.where(has, now - self._pos_t, np.inf), legs=legs, routes=routes,
            frame=self.frame)

    def _brakes(self, slots: NDArray[np.int64], healthy: NDArray[np.bool_],
                now: float) -> NDArray[np.bool_]:
        """Rows whose data went stale while the autopilot obeyed setpoints: brake, not silence.

        Silence would leave the autopilot flying its last velocity target for GUID_TIMEOUT or
        COM_OF_LOSS_T; a zero-velocity setpoint stops it wherever it is heard. Sent while the
        link still carries anything of the vehicle: its position is stale but not lost, or
        its heartbeat is still fresh.
        """
        alive = (self._state[slots] == _STALE) | (now - self._hb_t[slots] < self.d.heartbeat_timeout_s)
        brake: NDArray[np.bool_] = ~healthy & self._accepts[slots] & alive
        if self.d.auto_takeoff:
            brake &= ~self.takeoff_busy[slots]
        return brake

    def _accumulate(self, slots: NDArray[np.int64], pos: FloatArray, vel: FloatArray) -> None:
        """Add the horizontal distance since the previous counted fix; a jump is not travel.

        The step between two fixes is capped by the distance the reported ground speed covers
        in between: GNSS position noise (metres per fix) would otherwise add up to several
        times the real path, and Algorithm 1 would compare noise instead of travel.
        """
        fixes = self._fixes[slots]
        fresh = fixes != self._counted_fixes[slots]
        if not fresh.any():
            return
        t = self._pos_t[slots]
        last = self._last_enu[slots]
        # Horizontal, as `companion simulate` counts it (the paper's planar path length).
        step = np.hypot(pos[:, 0] - last[:, 0], pos[:, 1] - last[:, 1])
        dt = t - self._last_fix_t[slots]
        dt = np.where(np.isfinite(dt), np.maximum(dt, 0.0), 0.0)  # first fix: nothing to add
        plausible = step <= MAX_PLAUSIBLE_SPEED_MPS * dt + JUMP_SLACK_M
        speed = np.hypot(vel[:, 0], vel[:, 1])
        # Mean of the speeds reported at both ends: the path flown between the two fixes.
        flown = 0.5 * (speed + self._last_speed[slots]) * dt
        add = fresh & np.isfinite(step) & plausible
        self.travelled[slots[add]] += np.minimum(step, flown)[add]
        self._last_enu[slots[fresh]] = pos[fresh]
        self._last_fix_t[slots[fresh]] = t[fresh]
        self._last_speed[slots[fresh]] = speed[fresh]
        self._counted_fixes[slots[fresh]] = fixes[fresh]

    # Persistence of travelled distance (DaemonConfig.state_dir)

    def save_travelled(self, state_dir: str) -> None:
        """Write travelled distances atomically (rename) so a restart keeps them."""
        if not state_dir:
            return
        d = Path(state_dir)
        d.mkdir(parents=True, exist_ok=True)
        data = {v.key: float(self.travelled[v.slot]) for v in self.vehicles.values()}
        tmp = d / (TRAVELLED_FILE + ".tmp")
        with tmp.open("w", encoding="utf-8") as f:
            json.dump(data, f)
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(d / TRAVELLED_FILE)

    def load_travelled(self, state_dir: str) -> None:
        """Read travelled distances saved by a previous run (missing or bad file: start at 0)."""
        if not state_dir:
            return
        p = Path(state_dir) / TRAVELLED_FILE
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            log.warning("ignoring %s: %s", p, exc)
            return
        if not isinstance(data, dict):
            return
        by_key = {v.key: v for v in self.vehicles.values()}
        for k, val in data.items():
            # "SYSID@LINK"; a bare "SYSID" (older files) names the only vehicle with that id.
            k = str(k)
            v = by_key.get(k) or (self.find(None, int(k)) if k.isdigit() else None)
            if v is not None and isinstance(val, int | float) and math.isfinite(val) and val >= 0:
                self.travelled[v.slot] = float(val)


@dataclass
class Snapshot:
    """What the planner needs this tick (ENU, SI), plus the vehicles in the same order."""

    ids: NDArray[np.int64]
    pos: FloatArray
    vel: FloatArray
    goals: FloatArray
    travelled_m: FloatArray
    controllable: NDArray[np.bool_]
    extra_radius_m: FloatArray
    vehicles: list[Vehicle]
    slots: NDArray[np.int64]  # each row's vehicle slot (Fleet per-slot arrays, by_slot)
    healthy: NDArray[np.bool_]  # link state HEALTHY
    age_s: FloatArray  # age of each row's position
    brake: NDArray[np.bool_]  # stale, the autopilot last in GUIDED/OFFBOARD: zero setpoints
    hold_s: FloatArray  # the autopilot's hold time where the link loses frames, else 0



@dataclass(frozen=True)
class FleetSnapshot:
    """Every configured vehicle at one moment, as the status surfaces read it (rows in slot
    order; NaN where not known). Built by ``Fleet.status_snapshot``: copies, never the fleet's
    own arrays."""

    t_s: float
    ids: NDArray[np.int64]
    sysids: NDArray[np.int64]
    names: list[str]
    links: list[str]
    states: list[str]  # LinkState values
    modes: list[str]
    armed: list[bool]
    arrived: list[bool]
    has_pos: NDArray[np.bool_]
    pos: FloatArray  # (N, 3) ENU m, the last fix
    vel: FloatArray  # (N, 3) ENU m/s
    geo: FloatArray  # (N, 3) lat deg, lon deg, alt m
    goals: FloatArray  # (N, 3) ENU m
    age_s: FloatArray  # age of the last fix (inf: none yet)
    legs: list[str]  # "k/n" per row ("paused k/n" on hold)
    routes: list[tuple[int, FloatArray, int]]  # (id, points (K, 3) ENU m, leg) of multi-point routes
    frame: EnuFrame | None  # the shared ENU frame (None: no origin yet)
