"""Swarm mode as the daemon sees it: neighbours into the planner input, own states out.

The daemon calls, each tick: ``plan_input(own, now_utc_s)`` (own rows first, neighbours
appended; own rows braked when the swarm has gone silent), ``own_rows(out, n)`` on the
planner's output, and ``publish(...)`` with its own vehicles. ``run()`` is the named task
that keeps the broker connections (in the daemon's TaskGroup). Given the control socket's
re-tasking handlers, it also answers commands on the own vehicles' MQTT command topics
(companion.swarm.commands), on the daemon's loop between ticks like the control socket.
With ``[swarm] cells = true`` states travel on per-cell topics (companion.swarm.cells): the
tick also moves the cell subscriptions with the own vehicles and forgets neighbours that
have left the cells heard.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from companion.config import Config, GeoPoint
from companion.control import Handler
from companion.fleet import LinkState, Snapshot
from companion.geodesy import EnuFrame, enu_to_ned
from companion.planner import FleetInput, PlanOutput
from companion.ports import SwarmCounters
from companion.swarm.cells import CellGrid, CellView, view_m
from companion.swarm.client import SwarmClient
from companion.swarm.codec import (
    PresenceChange,
    StateValidator,
    Status,
    Topics,
    VehicleState,
)
from companion.swarm.commands import CommandCore
from companion.swarm.neighbours import NeighbourTable
from companion.swarm.security import BrokerSettings

log = logging.getLogger("companion.swarm")

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
REJECT_LOG_EVERY = 100  # log the first rejection of each reason, then every Nth


class SwarmNode:
    """Validator, neighbour table and MQTT client of one daemon, glued to its tick."""

    def __init__(self, cfg: Config, settings: BrokerSettings, *,
                 handlers: Mapping[str, Handler] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        if cfg.origin is None:
            raise ValueError("swarm mode needs an explicit origin")  # config.py refuses earlier
        s = cfg.swarm
        self.frame = EnuFrame(cfg.origin)
        self.topics = Topics(s.topic_prefix, s.swarm_name)
        self.own_ids = tuple(v.system_id for v in cfg.vehicles)
        self.validator = StateValidator(self.topics, s.max_clock_skew_s, s.state_stale_s)
        self.table = NeighbourTable(cfg.planner, s, self.frame, self.own_ids,
                                    cfg.daemon.stale_radius_growth_mps)
        self.commands = None if handlers is None else \
            CommandCore(self.topics, self.own_ids, handlers)
        self.cells = CellView(CellGrid(s.cell_size_m), view_m(cfg.planner, s)) if s.cells else None
        # A neighbour gone silent this close to a cell we do not hear may have flown into it.
        self.exit_margin_m = cfg.planner.max_speed_mps * s.state_stale_s
        self.forgotten = 0  # neighbours dropped because they left the cells heard
        self.client = SwarmClient(settings, self.topics, self.own_ids, self._on_message,
                                  commander=None if handlers is None else self._on_command,
                                  cells=self.cells, clock=clock)
        self.clock = clock
        self._seq = 0
        self.braking: set[int] = set()
        self.on_event: Callable[[int | None, str, str], None] | None = None  # daemon's event log

    async def run(self) -> None:
        """Keep the broker connections until cancelled."""
        await self.client.run()

    def _on_message(self, topic: str, payload: bytes, rx_utc_s: float) -> None:
        r = self.validator.check(topic, payload, rx_utc_s)
        if isinstance(r, VehicleState):
            self.table.update(r, rx_utc_s)
        elif isinstance(r, PresenceChange):
            if r.sysid not in self.own_ids:
                self.table.set_presence(r)
                log.info("sysid %d: swarm presence %s", r.sysid, r.presence)
        else:
            n = self.validator.rejected[r.reason]
            if n == 1 or n % REJECT_LOG_EVERY == 0:
                log.warning("swarm message rejected (%s, %d so far): %s on %s", r.reason, n,
                            r.detail, r.topic)
            self._emit(None, "swarm_reject", f"{r.reason}: {r.detail}")

    def _on_command(self, topic: str, payload: bytes, retained: bool,
                    rx_utc_s: float) -> tuple[str, bytes] | None:
        assert self.commands is not None
        r = self.commands.receive(topic, payload, retained, rx_utc_s)
        if r is None:
            return None
        what = f"MQTT {r.command or 'command'}" + (f" id {r.ident!r}" if r.ident else "")
        if r.reason is not None:
            n = self.commands.rejected[r.reason]
            if n == 1 or n % REJECT_LOG_EVERY == 0:
                log.warning("sysid %d: %s refused (%s, %d so far): %s", r.sysid, what, r.reason,
                            n, r.detail)
        elif r.duplicate:
            log.info("sysid %d: %s delivered again: answered as before", r.sysid, what)
        elif r.ok:
            log.info("sysid %d: %s: %s", r.sysid, what, r.detail)
        else:
            log.warning("sysid %d: %s not carried out: %s", r.sysid, what, r.detail)
        return r.topic, r.payload

    def _emit(self, sysid: int | None, event: str, detail: str) -> None:
        if self.on_event is not None:
            self.on_event(sysid, event, detail)

    # -- the tick -------------------------------------------------------------------------------

    def plan_input(self, own: FleetInput, now_utc_s: float) -> tuple[FleetInput, BoolArray]:
        """Own rows (braked ones made uncontrollable) followed by live neighbour rows; brake mask."""
        n = own.n
        ctrl = np.ones(n, dtype=bool) if own.controllable is None else own.controllable.copy()
        extra = np.zeros(n) if own.extra_radius_m is None else own.extra_radius_m
        if self.cells is not None:
            self._follow(own.pos, now_utc_s)
        brake = self.table.brake(own.pos, now_utc_s)
        self._note_brake(own, brake)
        nb = self.table.rows(own.pos, now_utc_s)
        # A fresh, flying neighbour runs its own planner: marking it controllable lets
        # Algorithm 1 pick one of the two to yield (both daemons reach the same choice);
        # its command is computed and dropped (own_rows).
        return FleetInput(
            ids=np.concatenate([own.ids, nb.ids]),
            pos=np.concatenate([own.pos, nb.pos]),
            vel=np.concatenate([own.vel, nb.vel]),
            goals=np.concatenate([own.goals, nb.goals]),
            travelled_m=np.concatenate([own.travelled_m, nb.travelled_m]),
            controllable=np.concatenate([ctrl & ~brake, nb.acts]),
            extra_radius_m=np.concatenate([extra, nb.extra_radius_m]),
            hold_s=None if own.hold_s is None else np.concatenate(
                [own.hold_s, np.zeros(nb.extra_radius_m.shape[0])]),
        ), brake

    def _follow(self, own_pos: FloatArray, now_utc_s: float) -> None:
        """Move the cell subscriptions with the own vehicles; forget who left the cells heard."""
        assert self.cells is not None
        # A vehicle with no position yet (NaN) has no cell: it neither leads nor publishes.
        pts = [(float(p[0]), float(p[1])) for p in np.asarray(own_pos).reshape(-1, 3)
               if np.isfinite(p[0]) and np.isfinite(p[1])]
        self.client.follow(pts)
        if self.cells.plan(pts).add:
            return  # the view is incomplete (connecting, or just moved): judge nobody yet
        stale_s = self.table.swarm.state_stale_s
        gone = [k for k, pos, age in self.table.ages(now_utc_s)
                if not self.cells.covers(float(pos[0]), float(pos[1]),
                                         self.exit_margin_m if age > stale_s else 0.0)]
        if gone:
            # Out of the cells heard, not lost: keeping it would leave a stale ghost whose
            # radius grows (or a brake) for an aircraft that is simply elsewhere.
            self.table.forget(gone)
            self.forgotten += len(gone)

    def _note_brake(self, own: FleetInput, brake: BoolArray) -> None:
        now = {int(i) for i in own.ids[brake]}
        for sysid in sorted(now - self.braking):
            log.warning("sysid %d: no neighbour state for %.1f s while one is near: brake and hold",
                        sysid, self.table.swarm.brake_after_s)
            self._emit(sysid, "swarm_brake", "neighbours silent")
        for sysid in sorted(self.braking - now):
            log.info("sysid %d: neighbour state again: brake released", sysid)
            self._emit(sysid, "swarm_brake_end", "")
        self.braking = now

    def publish(self, ids: Sequence[int], pos: FloatArray, vel: FloatArray, goals: FloatArray,
                travelled_m: FloatArray, statuses: Sequence[Status], age_s: FloatArray) -> int:
        """Publish own vehicles' states (ENU in; age_s: how old each position is); count sent."""
        if len(ids) == 0:
            return 0
        lat, lon, alt = self.frame.to_geodetic(np.asarray(pos, dtype=np.float64))
        glat, glon, galt = self.frame.to_geodetic(np.asarray(goals, dtype=np.float64))
        v_ned = enu_to_ned(np.asarray(vel, dtype=np.float64))
        grid = None if self.cells is None else self.cells.grid
        now = self.clock()
        sent = 0
        for j, sysid in enumerate(ids):
            self._seq += 1
            s = VehicleState(
                sysid=int(sysid),
                utc_ms=round((now - float(age_s[j])) * 1000.0),
                seq=self._seq,
                lat_deg=float(lat[j]), lon_deg=float(lon[j]), alt_m=float(alt[j]),
                vel_ned_mps=(float(v_ned[j, 0]), float(v_ned[j, 1]), float(v_ned[j, 2])),
                travelled_m=float(travelled_m[j]),
                goal=GeoPoint(float(glat[j]), float(glon[j]), float(galt[j])),
                status=statuses[j],
            )
            try:
                cell = None if grid is None else grid.cell(float(pos[j][0]), float(pos[j][1]))
                sent += self.client.publish(s, cell)
            except (ValueError, OverflowError) as exc:  # a value peers would refuse (NaN, infinity)
                log.warning("sysid %d: state not published: %s", s.sysid, exc)
        return sent

    def publish_snapshot(self, snap: Snapshot, held: BoolArray) -> int:
        """Publish the daemon's own vehicles whose position is fresh (ages from the snapshot)."""
        rows: list[int] = []
        statuses: list[Status] = []
        for j, v in enumerate(snap.vehicles):
            if v.state is not LinkState.HEALTHY:
                continue  # no fresh position: receivers see the last one age instead
            rows.append(j)
            statuses.append(
                "braking" if v.sysid in self.braking else
                "holding" if held[j] else
                "arrived" if v.arrived else
                "flying" if snap.controllable[j] else "manual")
        if not rows:
            return 0
        k = np.array(rows, dtype=np.int64)
        age = np.maximum(snap.age_s[k], 0.0)
        return self.publish([int(i) for i in snap.ids[k]], snap.pos[k], snap.vel[k], snap.goals[k],
                            snap.travelled_m[k], statuses, age)

    def status_line(self) -> str:
        """One line for STATUS= and the log."""
        c = self.client
        cells = "" if self.cells is None else (
            f", {len(self.cells.active)} cells ({self.cells.changes} changes, "
            f"{self.forgotten} left)")
        return (f"swarm {'up' if c.connected else 'DOWN'}: {len(self.table)} neighbours{cells}, "
                f"braking {sorted(self.braking)}; sent {c.published} dropped {c.dropped}; "
                f"{self.validator.summary()}"
                + (f"; {self.commands.summary()}" if self.commands is not None else ""))


def swarm_counters(node: SwarmNode) -> SwarmCounters:
    """The swarm's figures now, for the metrics (read from the node's public parts)."""
    c = node.client
    cmd = node.commands
    return SwarmCounters(
        connected=bool(c.connected), neighbours=len(node.table), braking=len(node.braking),
        published=c.published, dropped=c.dropped, accepted=node.validator.accepted,
        rejected=dict(node.validator.rejected),
        commands_answered=None if cmd is None else cmd.answered,
        commands_rejected={} if cmd is None else dict(cmd.rejected))


def own_rows(out: PlanOutput, n: int) -> PlanOutput:
    """The planner output of the first n rows (own vehicles); neighbours' commands dropped."""
    return PlanOutput(
        v_cmd=out.v_cmd[:n], arrived=out.arrived[:n], yielding=out.yielding[:n],
        escaping=out.escaping[:n], f_attract=out.f_attract[:n], f_uav=out.f_uav[:n],
        f_obstacle=out.f_obstacle[:n],
        # Escape targets naming UAV rows (-2 - j) may point at neighbour rows: keep as is.
        escape_target=out.escape_target[:n],
    )

