"""The control loop of `companion run`: fly the configured vehicles over their MAVLink links.

``DaemonCore`` is everything done per tick, sans-IO (bytes and times in, datagrams out);
what it shows the services is its base class companion.coreviews.CoreViews. ``Daemon``, its
asyncio layer, only moves bytes and keeps time: one TaskGroup with named tasks (one per link,
the control loop, our HEARTBEAT, STATUS, and the surfaces companion.assemble hands it: the
control socket and HTTP listener) feeding the core the loop's clock.

Why one file of ~780 lines: it holds one job, the control loop, as its two halves (the
sans-IO tick, ~450 lines, and the asyncio loop that drives it, ~180); they change together
(a new per-tick step is a core method and a line of the loop). Logging set-up
(companion.logsetup), signing keys (companion.keys), flight-log records
(companion.flightrecords), the service views (companion.coreviews) and the assembly with
the status surfaces and commands (companion.assemble) live outside it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import logging
import math
import signal
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from companion import mavlink as mc
from companion.config import Config, GeometryConfig, link_key, load_config
from companion.control import Handler
from companion.coreviews import CoreViews
from companion.errors import ConfigError, ConfigErrors, LinkError, ServiceError
from companion.fleet import Fleet, LinkState, Note, Outgoing, Snapshot
from companion.flightlog import FlightLog
from companion.flightrecords import keep_previous_log, legs_records, meta_record, step_columns
from companion.geodesy import enu_to_ned
from companion.guideworker import GuideRunner, InlineGuideRunner, ThreadGuideRunner, guide_step
from companion.keys import load_signing_key
from companion.mission.service import MissionService
from companion.planner import NO_TARGET, FleetInput, Planner, PlanOutput
from companion.ports import RetaskPort
from companion.scenario import obstacles_of, shapes_of
from companion.sdnotify import Notifier
from companion.swarm.node import SwarmNode, own_rows
from companion.swarm.security import broker_settings
from companion.takeoff import Command
from companion.traffic import TrafficTracker
from companion.transport import Link, LinkCore

log = logging.getLogger("companion.daemon")

HEARTBEAT_PERIOD_S = 1.0  # our own HEARTBEAT (mavlink-facts.md: about 1 Hz)
CONTROL_HEALTHY_S = 1.0  # no finished tick for this long: stop sending HEARTBEAT
STATUS_PERIOD_S = 2.0  # STATUS= for systemctl status
STATUS_LOG_EVERY = 5  # every 5th STATUS= also goes to the log (counters over time, soak)
WATCHDOG_DEFAULT_S = 1.0  # ping rate when WATCHDOG_USEC is not given
STATE_SAVE_PERIOD_S = 5.0  # travelled distance persisted this often
STOP_BRAKE_REPEATS = 3  # zero setpoints sent this many times on SIGTERM (UDP may drop one)
STOP_BRAKE_GAP_S = 0.05
STOP_DRAIN_S = 0.3  # time given to stream links to push the last bytes out
YAW_MIN_SPEED_MPS = 0.5  # slower than this the track has no direction: keep the last yaw
LATENCY_SAMPLES = 100_000


def _first_leaf(eg: BaseExceptionGroup[Any]) -> BaseException:
    e: BaseException = eg
    while isinstance(e, BaseExceptionGroup):
        e = e.exceptions[0]
    return e


class Surfaces(Protocol):
    """A service the Daemon runs beside its loops (companion.status.service.StatusService)."""

    def open(self) -> None:
        """Bind what it listens on, before READY=1."""

    def start(self, tg: asyncio.TaskGroup) -> None:
        """Add its named tasks."""


class _Stop(Exception):
    """Raised inside the TaskGroup to end every task after a clean shutdown."""


# --- Setup helpers ----------------------------------------------------------------------------


def plan_links(cfg: Config) -> dict[str, tuple[list[int], mc.Signing | None]]:
    """Group vehicle ids by link (normalised string) with that link's signing; ConfigErrors if bad."""
    errors: list[ConfigError] = []
    groups: dict[str, list[int]] = {}
    keys: dict[str, tuple[str, bytes, bool]] = {}
    for i, (v, vid) in enumerate(zip(cfg.vehicles, cfg.vehicle_ids(), strict=True)):
        if not v.link:
            errors.append(ConfigError(cfg.path, f"vehicle[{i}].link", "is required for companion run"))
            continue
        name = link_key(v.link)
        groups.setdefault(name, []).append(vid)
        if v.signing_key_file:
            try:
                key = load_signing_key(v.signing_key_file, cfg.path, f"vehicle[{i}].signing_key_file")
            except ConfigErrors as exc:
                errors += exc.errors
                continue
            prev = keys.get(name)
            if prev is not None and prev[1] != key:
                errors.append(ConfigError(cfg.path, f"vehicle[{i}].signing_key_file",
                                          f"differs from the key of another vehicle on {name}"))
            keys[name] = (v.signing_key_file, key, v.signing_required or
                          (prev[2] if prev else False))
        elif v.signing_required:
            errors.append(ConfigError(cfg.path, f"vehicle[{i}].signing_required",
                                      "needs signing_key_file"))
    if errors:
        raise ConfigErrors(errors)
    out: dict[str, tuple[list[int], mc.Signing | None]] = {}
    for name, ids in groups.items():
        k = keys.get(name)
        out[name] = (ids, mc.Signing(k[1], k[2]) if k else None)
    return out


def _command_encoder(o: Outgoing) -> Callable[[mc.MavlinkPeer], bytes]:
    """Encode ``o`` as a COMMAND_LONG with the peer that reaches its vehicle."""
    def encode(p: mc.MavlinkPeer) -> bytes:
        return p.command_long(o.sysid, o.compid, o.command.command, o.command.params)
    return encode


# --- The sans-IO core -------------------------------------------------------------------------

Datagram = tuple[str, Any, bytes]  # (link name, peer key on that link, bytes to write)
_MISSION_EVENTS = frozenset({mc.MissionCount, mc.MissionItem, mc.MissionAck, mc.MissionCurrent})


class DaemonCore(CoreViews):
    """Everything the daemon does per tick, sans-IO: bytes and times in, datagrams out.

    ``receive`` takes what arrived on a link (with the time it arrived), ``tick`` runs one
    control tick and returns the datagrams to write; time is whatever the caller says, so a
    test can run it against simulated vehicles faster than real time.
    """

    def __init__(self, cfg: Config, *, wall_clock: Callable[[], float] = time.time,
                 commands: Callable[[RetaskPort], Mapping[str, Handler]] | None = None) -> None:
        self.cfg = cfg
        self._wall = wall_clock  # only for MAVLink signing timestamps
        self.fleet = Fleet(cfg)
        self.fleet.load_travelled(cfg.daemon.state_dir)
        self.links: dict[str, LinkCore] = {}
        self.planner: Planner | None = None
        # The sans-IO core runs the global guide inline; the Daemon gives it a worker thread.
        self.guide_runner: GuideRunner = InlineGuideRunner()
        self.swarm: SwarmNode | None = None
        if cfg.swarm.enabled:
            # The control socket's goto, route, hold, resume, also on the MQTT command topics.
            self.swarm = SwarmNode(cfg, broker_settings(cfg),  # ConfigErrors: exit 78
                                   handlers=None if commands is None else commands(self))
            self.swarm.on_event = self._event
        self.flight_log: FlightLog | None = None
        self.traffic = TrafficTracker(cfg.adsb)  # manned aircraft heard on any vehicle link
        self._now = 0.0  # the latest time passed in (flight-log timestamps)
        self.finished = False  # exit_when_arrived and every vehicle has arrived
        self._last_tick_done = -math.inf
        n = len(cfg.vehicles)
        self._released_at = np.full(n, np.nan)  # per slot: first controllable time (depart_after_s)
        self._commanded_t = np.full(n, -np.inf)  # per slot: last setpoint time
        self._prev: dict[str, set[int]] = {"yield": set(), "escape": set()}
        self._yaw = np.full(n, np.nan)  # per slot: last commanded yaw (NED rad), NaN: none yet
        self._last_save = 0.0
        self.ticks = 0
        self.overruns = 0  # counted by the clock owner
        self.latency_s: deque[float] = deque(maxlen=LATENCY_SAMPLES)
        self.tick_s: deque[float] = deque(maxlen=LATENCY_SAMPLES)  # compute time, by the clock owner
        self.tick_cpu_s: deque[float] = deque(maxlen=LATENCY_SAMPLES)  # its CPU time (no waits)
        self.setpoints_sent = 0
        self.setpoints_by_slot = np.zeros(n, dtype=np.int64)  # per slot (status: setpoint rate)
        self._rejected_seen: Counter[str] = Counter()  # as of the last rejections_line()
        self._links_by_index: list[LinkCore] = []
        self._slot_link = np.zeros(n, dtype=np.int64)  # per slot: index into _links_by_index
        slot_of = {v.vid: v.slot for v in self.fleet.by_slot}
        for name, (vids, signing) in plan_links(cfg).items():
            link = self._make_link(name, signing, len(vids))
            self.links[name] = link
            self._slot_link[[slot_of[vid] for vid in vids]] = len(self._links_by_index)
            self._links_by_index.append(link)
        self.missions = MissionService(cfg, self.fleet, self._send_to, self._event,
                                       self._apply_geometry)

    def _make_link(self, name: str, signing: mc.Signing | None, n_vehicles: int) -> LinkCore:
        return LinkCore(name, self._peer_factory(signing), n_vehicles)

    def _peer_factory(self, signing: mc.Signing | None) -> Any:
        def make() -> mc.MavlinkPeer:
            return mc.MavlinkPeer(signing=signing, now_unix_s=self._wall())
        return make

    def open_flight_log(self) -> None:
        """Open ``[daemon] flight_log`` (if set) and write its meta record at t = 0."""
        if self.cfg.daemon.flight_log:
            path = Path(self.cfg.daemon.flight_log)
            keep_previous_log(path)
            self.flight_log = FlightLog(path)
            self.flight_log.write(self._meta(), 0.0)

    def close(self) -> None:
        """Persist travelled distances, stop the guide's worker and close the flight log."""
        self.guide_runner.close()
        self.fleet.save_travelled(self.cfg.daemon.state_dir)
        if self.flight_log is not None:
            self.flight_log.close()

    # Bytes in, bytes out

    def receive(self, link: str, peer: Any, data: bytes, now: float) -> None:
        """Bytes that arrived at ``now`` (s since start) from ``peer`` on ``link``."""
        self._now = now
        handle = self.fleet.handle
        for ev in self.links[link].receive(data, peer, now):
            if type(ev) in _MISSION_EVENTS:
                self.missions.receive(ev, now, link)  # type: ignore[arg-type]
            elif isinstance(ev, mc.AdsbVehicle):
                self._on_adsb(ev, now, link)
            else:
                handle(ev, now, link)

    def _send_to(self, v: Any, encode: Callable[[mc.MavlinkPeer], bytes]) -> None:
        """Queue one frame for vehicle ``v`` on its link (the mission protocol's requests)."""
        self._links_by_index[int(self._slot_link[v.slot])].send(v.sysid, encode)

    def _apply_geometry(self, g: GeometryConfig) -> None:
        """A fence downloaded from the autopilot replaces the fence and exclusion zones."""
        geo = dataclasses.replace(self.cfg.geometry, fence=g.fence, exclusions=g.exclusions)
        self.cfg = dataclasses.replace(self.cfg, geometry=geo)
        self.missions.cfg = self.cfg
        if self.planner is not None and self.fleet.frame is not None:
            self.planner.reconfigure(self.cfg.planner, obstacles_of(self.cfg, self.fleet.frame),
                                     shapes_of(self.cfg, self.fleet.frame))

    def _on_adsb(self, ev: mc.AdsbVehicle, now: float, link: str) -> None:
        """An aircraft one of our vehicles heard: tracked, and logged as a `traffic` record."""
        f = self.fleet
        if f.find(link, ev.sysid) is None:
            f.rejected["adsb_unknown_sysid"] += 1  # only our own autopilots relay traffic
            return
        if f.frame is None or ev.lat_deg is None or ev.lon_deg is None:
            f.rejected["adsb_no_origin"] += 1  # no frame to place it in before the first fix
            return
        alt = ev.alt_m if ev.alt_m is not None else f.frame.origin.alt_m
        enu = f.frame.from_geodetic(np.array(ev.lat_deg), np.array(ev.lon_deg), np.array(alt))
        if self.traffic.report(ev, enu, now, link) and self.flight_log is not None:
            self.flight_log.write({
                "type": "traffic", "icao": ev.icao, "callsign": ev.callsign, "sysid": ev.sysid,
                "enu": [float(enu[0]), float(enu[1]), float(enu[2]) if ev.alt_m is not None
                        else None],
                "heading_deg": None if ev.heading_rad is None else math.degrees(ev.heading_rad),
                "speed_h_mps": ev.speed_h_mps, "climb_mps": ev.climb_mps, "tslc_s": ev.tslc_s,
                "flags": ev.flags}, now)

    def tick(self, now: float, dt_s: float | None = None) -> list[Datagram]:
        """One control tick at ``now`` (s since start); the datagrams to write, oldest first."""
        self._now = now
        self._tick(now, dt_s if dt_s is not None else 1.0 / self.cfg.planner.tick_rate_hz)
        self._last_tick_done = now
        return self._take()

    def heartbeat(self, now: float) -> list[Datagram]:
        """Our HEARTBEAT on every link, only while the control loop is healthy."""
        self._now = now
        if now - self._last_tick_done < CONTROL_HEALTHY_S:
            wall = self._wall()
            for link in self.links.values():
                link.set_time(wall)
                link.broadcast(lambda p: p.heartbeat())
        return self._take()

    def last_setpoint_s(self, vid: int) -> float:
        """When vehicle ``vid`` last got a setpoint queued (-inf: never)."""
        return float(self._commanded_t[self.fleet.vehicles[vid].slot])

    def recently_commanded(self, now: float) -> list[int]:
        """Vehicle ids that got a setpoint in the last 2 s (the ones to brake on a stop)."""
        recent = np.flatnonzero(now - self._commanded_t < 2.0).tolist()
        return [self.fleet.by_slot[s].vid for s in recent]

    def brake(self, vids: list[int], now: float) -> list[Datagram]:
        """One zero-velocity setpoint to each of ``vids`` (holding the last yaw in yaw mode)."""
        self._now = now
        vs = self.fleet.vehicles
        slots = np.array([vs[vid].slot for vid in vids if vid in vs], dtype=np.int64)
        # Keep the commanded heading: with yaw ignored ArduCopter picks its own.
        yaw = self._yaw[slots] if self.cfg.daemon.setpoint_mask == "velocity+yaw" \
            else np.full(slots.shape[0], np.nan)
        self._send_rows(slots, np.zeros((slots.shape[0], 3)), yaw, now)
        return self._take()

    def hand_over(self, vids: list[int]) -> list[Datagram]:
        """PX4 vehicles of ``vids`` in OFFBOARD: DO_SET_MODE AUTO.LOITER (Hold), before silence.

        A stopping daemon's setpoints end; PX4 would take its offboard-loss failsafe
        COM_OF_LOSS_T later. Hold is where that failsafe would go anyway, without the
        failsafe. ArduCopter needs nothing: GUIDED holds once the zero target times out.
        """
        f = self.fleet
        for vid in vids:
            v = f.vehicles.get(vid)
            if v is None or v.hb is None or v.hb.autopilot != mc.MAV_AUTOPILOT_PX4 \
                    or not v.hb.accepts_setpoints:
                continue
            link = self._links_by_index[int(self._slot_link[v.slot])]
            hold = Command(mc.MAV_CMD_DO_SET_MODE, (float(mc.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                                    float(mc.PX4_MAIN_AUTO),
                                                    float(mc.PX4_AUTO_LOITER)))
            link.send(v.sysid, _command_encoder(Outgoing(vid, v.sysid, v.compid, hold)))
        return self._take()

    def _take(self) -> list[Datagram]:
        out: list[Datagram] = []
        for name, link in self.links.items():
            if link.outbox:
                out += [(name, key, data) for key, data in link.take()]
        return out

    # The tick

    def _tick(self, now: float, dt_s: float) -> None:
        """Telemetry -> planner -> setpoints (queued on the links)."""
        f = self.fleet
        d = self.cfg.daemon
        f.update(now)
        if self.missions.active:
            self.missions.poll(now)
        snap = f.snapshot(now)
        out: PlanOutput | None = None
        ctrl = snap.controllable
        held = np.zeros_like(ctrl)
        if snap.ids.shape[0]:
            if self.planner is None:
                assert f.frame is not None
                self.planner = Planner(self.cfg.planner, obstacles_of(self.cfg, f.frame),
                                       shapes_of(self.cfg, f.frame), self.cfg.adsb)
            rel = self._released_at[snap.slots]
            first = ctrl & np.isnan(rel)
            self._released_at[snap.slots[first]] = now
            rel = np.where(first, now, rel)
            held = ctrl & (now - rel < f.depart_after_s[snap.slots])
            plan_ctrl = ctrl & ~held
            inp = FleetInput(snap.ids, snap.pos, snap.vel, snap.goals, snap.travelled_m,
                             plan_ctrl, snap.extra_radius_m,
                             snap.hold_s if snap.hold_s.any() else None)
            if self.swarm is not None:  # neighbours appended; own rows braked on silence
                inp, brake = self.swarm.plan_input(inp, time.time())
                held |= brake
            traffic = self.traffic.tracks(now) if self.cfg.adsb.enabled else None
            out = own_rows(self.planner.step(inp, dt_s, traffic), snap.ids.shape[0])
            self._send_all(snap, out, held, now)
            # The global guide runs after the setpoints are out (its worker, if any, meanwhile).
            for vid, route in guide_step(self.planner, self.guide_runner):
                if self.flight_log is not None:
                    self.flight_log.write({"type": "route", "id": vid, "points": route}, now)
            self._decisions(snap, out, inp.ids)
            if traffic is not None and traffic.k:
                self._threats(traffic, snap)
            if self.swarm is not None:
                self.swarm.publish_snapshot(snap, held)
        for o in f.poll(now):
            v = f.vehicles.get(o.vid)
            if v is not None:
                link = self._links_by_index[int(self._slot_link[v.slot])]
                link.send(o.sysid, _command_encoder(o))
                log.debug("%s: command %d %s", f.label(o.vid), o.command.command, o.command.params)
        for n in f.drain_notes():
            self._note(n)
        if f.routes.assigned:
            self._log_legs()
        if self.flight_log is not None and snap.ids.shape[0]:
            self._log_step(snap, out, now)
        if d.state_dir and now - self._last_save >= STATE_SAVE_PERIOD_S:
            self._last_save = now
            f.save_travelled(d.state_dir)
        if d.exit_when_arrived and f.vehicles and all(v.arrived for v in f.vehicles.values()):
            if not self.finished:
                log.info("every vehicle has arrived: exiting")
            self.finished = True
        self.ticks += 1

    def _send_all(self, snap: Snapshot, out: PlanOutput, held: np.ndarray[Any, Any],
                  now: float) -> None:
        """This tick's setpoints, one batch per link: the planner's, or zero (held, arrived)."""
        vs = snap.vehicles
        was = np.array([v.arrived for v in vs], dtype=bool)
        routes = self.fleet.routes
        at_end = out.arrived & routes.done(snap.slots)  # a waypoint on the way is no arrival
        for j in np.flatnonzero(at_end & ~was).tolist():
            vs[j].arrived = True
            self._event(vs[j].vid, "arrived", f"at {np.round(snap.pos[j], 1).tolist()}")
        arrived = was | at_end
        ctrl = snap.controllable
        stream = np.zeros_like(ctrl)  # PX4 wants a setpoint stream before it takes OFFBOARD
        if self.cfg.daemon.auto_takeoff:
            stream = ~ctrl & snap.healthy & self.fleet.takeoff_stream[snap.slots]
        v_ned = enu_to_ned(out.v_cmd)
        brake = snap.brake  # stale: brake rather than leave it flying its last target
        stop = held | stream | brake | (arrived & self.fleet.stop_on_arrival[snap.slots])
        cap = routes.speed_mps[snap.slots]
        if not np.isnan(cap).all():  # a leg's speed (route speed_mps, DO_CHANGE_SPEED)
            h = np.hypot(v_ned[:, 0], v_ned[:, 1])
            scale = np.where(np.isfinite(cap) & (h > cap), cap / np.maximum(h, 1e-9), 1.0)
            v_ned[:, :2] *= scale[:, None]
        v_ned[stop] = 0.0
        yaw = np.full(len(vs), np.nan)
        if self.cfg.daemon.setpoint_mask == "velocity+yaw":
            yaw[ctrl] = self._track_yaw(snap.slots[ctrl], v_ned[ctrl])
            yaw[brake] = self._yaw[snap.slots[brake]]  # hold the commanded heading
        rows = np.flatnonzero(ctrl | stream | brake)
        sent = self._send_rows(snap.slots[rows], v_ned[rows], yaw[rows], now)
        flying = ctrl[rows] & sent
        self.latency_s.extend(snap.age_s[rows[flying]].tolist())

    def _track_yaw(self, slots: np.ndarray[Any, Any],
                   v_ned: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
        """Yaw along the track (NED: 0 north, clockwise); slow: keep the last or current heading."""
        last = self._yaw[slots]
        moving = np.hypot(v_ned[:, 0], v_ned[:, 1]) >= YAW_MIN_SPEED_MPS
        hdg = self.fleet.headings(slots)
        yaw = np.where(moving, np.arctan2(v_ned[:, 1], v_ned[:, 0]),
                       np.where(np.isnan(last), hdg, last))
        self._yaw[slots] = yaw
        return yaw

    def _send_rows(self, slots: np.ndarray[Any, Any], v_ned: np.ndarray[Any, Any],
                   yaw: np.ndarray[Any, Any], now: float) -> np.ndarray[Any, Any]:
        """Queue one setpoint per row (vehicle slot) on its link; which rows could be sent."""
        boot_ms = int(now * 1000.0)  # time_boot_ms: ms since the daemon started
        sent = np.zeros(slots.shape[0], dtype=bool)
        link = self._slot_link[slots]
        order = np.argsort(link, kind="stable")
        cuts = np.flatnonzero(np.diff(link[order])) + 1
        for rows in np.split(order, cuts) if order.size else []:
            core = self._links_by_index[int(link[rows[0]])]
            s = slots[rows]
            sent[rows] = core.send_setpoints(self.fleet.sysid[s], self.fleet.compid[s], boot_ms,
                                             v_ned[rows], yaw[rows])
        done = slots[sent]
        self._commanded_t[done] = now
        self.setpoints_sent += int(done.shape[0])
        self.setpoints_by_slot[done] += 1
        return sent

    def _decisions(self, snap: Snapshot, out: PlanOutput, planned_ids: np.ndarray[Any, Any]) -> None:
        """Every yield / escape decision, start and end, to the log and the flight log.

        ``planned_ids``: the ids of the planner's input rows (own vehicles, then swarm
        neighbours), which escape targets on UAVs refer to.
        """
        n_own = snap.ids.shape[0]
        for key, arr in (("yield", out.yielding), ("escape", out.escaping)):
            rows = np.flatnonzero(arr)
            row_of = dict(zip(snap.ids[rows].tolist(), rows.tolist(), strict=True))
            now_set = set(row_of)
            prev = self._prev[key]
            for vid in sorted(now_set - prev):
                j = row_of[vid]
                if key == "yield":
                    detail = f"f_u {np.round(out.f_uav[j, :2], 2).tolist()}"
                else:
                    target = int(out.escape_target[j])
                    detail = f"around {self._target_name(target, planned_ids, n_own)}"
                self._event(vid, key, detail)
            for vid in sorted(prev - now_set):
                self._event(vid, f"{key}_end", "")
            self._prev[key] = now_set

    def _target_name(self, target: int, planned_ids: np.ndarray[Any, Any], n_own: int) -> str:
        """An escape target as a log reader knows it (PlanOutput.escape_target's coding)."""
        if target >= 0:
            obs = self.cfg.obstacles
            name = obs[target].name if target < len(obs) else ""
            return f"obstacle {name or target}"
        if target == NO_TARGET:
            return "no target"
        row = -2 - target
        vid = int(planned_ids[row])
        return self.fleet.label(vid) if row < n_own else f"swarm neighbour {vid}"

    # Reload

    def reload(self) -> None:
        """SIGHUP: take new gains, goals, obstacles; a bad file is refused and the old one flies."""
        path = self.cfg.path
        try:
            new = load_config(path)
            plan_links(new)  # key files and links must still be valid
        except ConfigErrors as exc:
            for e in exc.errors:
                log.error("reload refused: %s", e.one_line())
            self._event(None, "reload", {"ok": False, "errors": [e.one_line() for e in exc.errors]})
            return
        kept = []

        def who(cfg: Config) -> list[tuple[str, int]]:
            return [(link_key(v.link), v.system_id) for v in cfg.vehicles]

        if who(new) != who(self.cfg):
            kept.append("vehicles/links (restart to change)")
        if new.origin != self.cfg.origin:
            kept.append("origin (restart to change)")
        if kept:
            # Links stay as they are: keep the old vehicle list, take new goals where they match.
            by_key = dict(zip(who(new), new.vehicles, strict=True))
            vehicles = tuple(
                dataclasses.replace(by_key[k], link=ov.link) if k in by_key else ov
                for k, ov in zip(who(self.cfg), self.cfg.vehicles, strict=True))
            new = dataclasses.replace(new, vehicles=vehicles)
        new = dataclasses.replace(new, origin=self.cfg.origin)
        new = self.missions.carry(new)
        self.cfg = new
        self.fleet.reconfigure(new)
        self.missions.reload(new, self._now)
        if self.planner is not None and self.fleet.frame is not None:
            self.planner.reconfigure(new.planner, obstacles_of(new, self.fleet.frame),
                                     shapes_of(new, self.fleet.frame), new.adsb)
        self.traffic.cfg = new.adsb
        msg = "config reloaded" + (f"; unchanged: {', '.join(kept)}" if kept else "")
        log.info("%s", msg)
        self._event(None, "reload", {"ok": True, "kept": kept})

    # Logs

    def _threats(self, traffic: Any, snap: Snapshot) -> None:
        """Log every aircraft once, when it first threatens one of ours (closest approach)."""
        for a in self.traffic.new_threats(traffic, snap.ids, snap.pos, snap.vel):
            cs = self.traffic.callsign(a.icao)
            detail = {"icao": f"{a.icao:06X}", "callsign": cs, "in_s": round(a.t_s, 1),
                      "horizontal_m": round(a.horizontal_m, 1),
                      "vertical_m": round(a.vertical_m, 1) if math.isfinite(a.vertical_m)
                      else None}
            log.warning("%s: traffic %06X%s: closest predicted approach %.0f m horizontal, %s "
                        "vertical in %.1f s", self.fleet.label(a.vid), a.icao,
                        f" ({cs})" if cs else "", a.horizontal_m,
                        f"{a.vertical_m:.0f} m" if math.isfinite(a.vertical_m) else "unknown",
                        a.t_s)
            self._log_event(a.vid, "traffic", detail)

    def _note(self, n: Note) -> None:
        level = logging.INFO
        if n.event == "link":
            new_state = n.detail.partition(" -> ")[2].partition(" ")[0]
            if new_state in (LinkState.STALE.value, LinkState.LOST.value):
                level = logging.WARNING
        log.log(level, "%s: %s: %s", self.fleet.label(n.vid), n.event, n.detail)
        self._log_event(n.vid, n.event, n.detail)

    def _event(self, vid: int | None, event: str, detail: Any) -> None:
        log.info("%s: %s%s", self.fleet.label(vid), event, f": {detail}" if detail else "")
        self._log_event(vid, event, detail)

    def _log_event(self, vid: int | None, event: str, detail: Any) -> None:
        if self.flight_log is not None:
            v = self.fleet.vehicles.get(vid) if vid is not None else None
            self.flight_log.write({"type": "event", "sysid": v.sysid if v else None,
                                   "id": vid, "event": event, "detail": detail}, self._now)

    def _meta(self) -> dict[str, Any]:
        return meta_record(self.cfg, self.fleet.frame)

    def _log_legs(self) -> None:
        """A ``legs`` record for every route assigned since the last (plots mark the legs)."""
        routes = self.fleet.routes
        slots, routes.assigned = routes.assigned, []
        if self.flight_log is None:
            return
        for rec in legs_records(routes, self.fleet.by_slot, slots):
            self.flight_log.write(rec, self._now)

    def _log_step(self, snap: Snapshot, out: PlanOutput | None, now: float) -> None:
        assert self.flight_log is not None
        sent = (self._commanded_t[snap.slots] == now).tolist()
        self.flight_log.write_step(now, *step_columns(snap, out, sent))

    def record_event(self, vid: int | None, event: str, detail: Any) -> None:
        """One log line and one flight-log event."""
        self._event(vid, event, detail)


# --- The asyncio service ------------------------------------------------------------------------


class Daemon(DaemonCore):
    """The service: ``run()`` opens the links and drives the core with the loop's clock."""

    def __init__(self, cfg: Config, *, notifier: Notifier | None = None,
                 commands: Callable[[RetaskPort], Mapping[str, Handler]] | None = None,
                 surfaces: Callable[[Daemon], Surfaces] | None = None) -> None:
        self.notifier = notifier or Notifier()
        self._io: dict[str, Link] = {}
        self._surfaces = surfaces
        super().__init__(cfg, commands=commands)
        self.guide_runner = ThreadGuideRunner()  # the control loop never waits for a route
        self._t0 = 0.0
        self._stop = asyncio.Event()
        self._reload = False
        self.exit_code = 0
        self._last_watchdog = -math.inf
        self._frozen_heard = -1  # vehicles heard when the heap was last frozen

    def _make_link(self, name: str, signing: mc.Signing | None, n_vehicles: int) -> LinkCore:
        link = Link(name, self._on_bytes, self._peer_factory(signing), n_vehicles)
        self._io[name] = link
        return link

    def stop(self) -> None:
        """Ask for a clean stop, as SIGTERM does (brake, hand over, close)."""
        self._stop.set()

    def now(self) -> float:
        """Seconds since the daemon started (monotonic, the loop's clock)."""
        return asyncio.get_running_loop().time() - self._t0

    def _on_bytes(self, link: Link, key: Any, data: bytes) -> None:
        """Received bytes (called from the transports, on the loop): to the core, stamped now."""
        self.receive(link.name, key, data, self.now())

    def _write(self, out: list[Datagram]) -> None:
        io = self._io
        for name, key, data in out:
            io[name].write(data, key)

    # Lifecycle

    async def run(self) -> int:
        """Run until SIGTERM/SIGINT (or every vehicle arrived with exit_when_arrived)."""
        loop = asyncio.get_running_loop()
        self._t0 = loop.time()
        self.open_flight_log()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self._stop.set)
        loop.add_signal_handler(signal.SIGHUP, self._request_reload)
        try:
            async with asyncio.TaskGroup() as tg:
                for name, link in self._io.items():
                    tg.create_task(link.run(), name=f"link {name}")
                tg.create_task(self._supervise(), name="supervisor")
        except BaseExceptionGroup as eg:
            _, rest = eg.split(_Stop)
            if rest is not None:
                link_errors, _ = rest.split((LinkError, ServiceError, ConfigErrors))
                if link_errors is not None:  # e.g. a UDP port in use: one line, exit 1
                    raise _first_leaf(link_errors) from None
                raise
        finally:
            for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
                loop.remove_signal_handler(sig)
            self._close()
        return self.exit_code

    async def _supervise(self) -> None:
        """Wait for the links, announce READY, run the loops, and stop cleanly."""
        for link in self._io.values():
            await link.started.wait()
        log.info("links open: %s", ", ".join(self.links))
        # Control socket, live map, metrics (companion.assemble): bound before READY.
        status = self._surfaces(self) if self._surfaces is not None else None
        if status is not None:
            status.open()
        self.notifier.notify("READY=1", f"STATUS={self.status_line()}")
        async with asyncio.TaskGroup() as tg:
            control = tg.create_task(self._control_loop(), name="control")
            tg.create_task(self._heartbeat_loop(), name="heartbeat")
            tg.create_task(self._status_loop(), name="status")
            if status is not None:
                status.start(tg)
            if self.swarm is not None:
                tg.create_task(self.swarm.run(), name="swarm")
            await self._stop.wait()
            control.cancel()
            await self._shutdown()
            raise _Stop

    async def _shutdown(self) -> None:
        """Brake every vehicle we were commanding, then let the bytes out."""
        self.notifier.notify("STOPPING=1")
        recent = self.recently_commanded(self.now())
        log.info("stopping: zero velocity to %d vehicle(s)", len(recent))
        for k in range(STOP_BRAKE_REPEATS):
            self._write(self.brake(recent, self.now()))
            if k + 1 < STOP_BRAKE_REPEATS:
                await asyncio.sleep(STOP_BRAKE_GAP_S)
        for _ in range(STOP_BRAKE_REPEATS):  # UDP may drop one; a repeated mode change is harmless
            self._write(self.hand_over(recent))
        self._event(None, "stop", f"braked {sorted(recent)}")
        await asyncio.sleep(STOP_DRAIN_S if any(
            ln.endpoint.kind in ("tcp", "serial") for ln in self._io.values()) else 0.0)

    def _close(self) -> None:
        self.close()
        self.notifier.close()
        for h in logging.getLogger().handlers:
            h.flush()

    def _request_reload(self) -> None:
        self._reload = True

    # Loops

    async def _control_loop(self) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            period = 1.0 / self.cfg.planner.tick_rate_hz
            if self._reload:
                self._reload = False
                self.reload()
            t_start, cpu_start = loop.time(), time.thread_time()
            self._write(self.tick(t_start - self._t0, period))
            t_end = loop.time()
            self.tick_s.append(t_end - t_start)
            self.tick_cpu_s.append(time.thread_time() - cpu_start)
            self._last_tick_done = t_end - self._t0
            self._watchdog(t_end - self._t0)
            self._freeze_heap()
            if self.finished:
                self._stop.set()
            if self._stop.is_set():
                return
            next_t += period
            if next_t < t_end:
                self.overruns += 1
                next_t = t_end  # do not try to catch up with a burst of ticks
            await asyncio.sleep(next_t - t_end)

    async def _heartbeat_loop(self) -> None:
        while True:
            self._write(self.heartbeat(self.now()))
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    async def _status_loop(self) -> None:
        k = 0
        while True:
            await asyncio.sleep(STATUS_PERIOD_S)
            line = self.status_line()
            self.notifier.notify(f"STATUS={line}")
            k += 1
            if k % STATUS_LOG_EVERY == 0:
                log.info("status: %s", line)
                refused = self.rejections_line()
                if refused:
                    log.warning("input refused in the last %.0f s: %s",
                                STATUS_LOG_EVERY * STATUS_PERIOD_S, refused)

    def _freeze_heap(self) -> None:
        """Exempt long-lived state from the cyclic GC each time more vehicles have been heard.

        Parsers, routes and planner memory appear when a vehicle is first heard and live as
        long as the daemon; a full collection walking them at 1000 vehicles costs a tick's
        whole budget (benchmarks/bench_stack.py prints it), while what a tick allocates is
        freed by reference counting.
        """
        heard = self.fleet.heard()
        if heard > self._frozen_heard:
            self._frozen_heard = heard
            gc.freeze()

    def _watchdog(self, now: float) -> None:
        """WATCHDOG=1 only from here: a hung control loop gets the service restarted."""
        interval = self.notifier.watchdog_interval_s or WATCHDOG_DEFAULT_S
        if now - self._last_watchdog >= interval:
            self._last_watchdog = now
            self.notifier.notify("WATCHDOG=1")
