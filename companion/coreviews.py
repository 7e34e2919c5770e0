"""What the daemon core shows of itself: the views and named operations of companion.ports,
and the STATUS= lines. A part of DaemonCore (its base class): it reads the core's own state,
which no service may.
"""

from __future__ import annotations

from collections import Counter, deque
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion import mavlink as mc
from companion.config import Config, Point, RoutePoint
from companion.fleet import Fleet, FleetSnapshot, LinkState, Vehicle
from companion.geodesy import EnuFrame
from companion.geometry.shapes import Shapes
from companion.mission.service import target_problems
from companion.planner import Planner
from companion.ports import DaemonCounters
from companion.scenario import resolve_point
from companion.swarm.node import SwarmNode, swarm_counters
from companion.transport import LinkCore

TICK_WINDOW = 100  # tick-time percentiles in STATUS= are over the last this many ticks
STATUS_LEGS_MAX = 8  # STATUS= names the legs of this many vehicles on routes, then counts the rest


class CoreViews:
    """DaemonCore's side facing the services (StatusSource, MetricsSource, RetaskPort)."""

    # Set by DaemonCore.__init__.
    cfg: Config
    fleet: Fleet
    planner: Planner | None
    swarm: SwarmNode | None
    links: dict[str, LinkCore]
    ticks: int
    overruns: int
    tick_s: deque[float]
    setpoints_sent: int
    _now: float
    _prev: dict[str, set[int]]
    _commanded_t: NDArray[np.float64]
    _rejected_seen: Counter[str]

    def refused_input(self) -> tuple[mc.LinkCounters, int, Counter[str]]:
        """Every link's counters merged, datagrams over budget, and refusals by reason."""
        c = mc.LinkCounters()
        ingress = 0
        for link in self.links.values():
            c.merge(link.counters)
            ingress += link.ingress_dropped
        reasons = c.rejected + self.fleet.rejected
        reasons.update({f"sig_{k}": n for k, n in c.signing.items()})
        return c, ingress, reasons

    def _rejections(self) -> Counter[str]:
        """Every input refused so far, by reason, frames that failed their CRC included."""
        c, ingress, reasons = self.refused_input()
        # Message ids of a newer dialect are not refused input: PX4 main sends CURRENT_MODE,
        # CURRENT_EVENT_SEQUENCE and others (~2 frames/s, measured on PX4 SITL). They are
        # counted on the status line (unknown_id) and in the metrics, not warned about.
        reasons.update({k: n for k, n in (("bad_crc", c.bad_crc), ("ingress_dropped", ingress)) if n})
        return reasons

    def rejections_line(self) -> str:
        """What was refused since the last call, one line by reason ('' if nothing).

        The log gets this once per STATUS_LOG_EVERY status periods at most: hostile input
        costs one line per period, however much of it there is.
        """
        now = self._rejections()
        new = now - self._rejected_seen
        self._rejected_seen = now
        return ", ".join(f"{k}={n}" for k, n in sorted(new.items()))

    def status_line(self) -> str:
        """STATUS= text: vehicle counts by state, flying, counters of rejected input."""
        counts = {s: 0 for s in LinkState}
        flying = 0
        for v in self.fleet.vehicles.values():
            counts[v.state] += 1
            flying += v.controllable()
        c, ingress, reasons = self.refused_input()
        rej = sum(reasons.values())
        recent = sorted(list(self.tick_s)[-TICK_WINDOW:])
        p50, p99 = ((recent[len(recent) // 2], recent[min(len(recent) - 1,
                                                           int(len(recent) * 0.99))])
                    if recent else (0.0, 0.0))
        by_reason = ",".join(f"{k}={n}" for k, n in sorted(reasons.items()))
        return (f"{len(self.fleet.vehicles)} vehicles: "
                + ", ".join(f"{n} {s.value}" for s, n in counts.items())
                + f"; {flying} commanded; ticks {self.ticks} overruns {self.overruns} "
                f"tick_p50_ms {p50 * 1e3:.2f} tick_p99_ms {p99 * 1e3:.2f}; "
                f"rejected {rej} bad_crc {c.bad_crc} bad_sig {c.bad_signature} "
                f"unknown_id {c.unknown_id} ingress_dropped {ingress}"
                + (f" [{by_reason}]" if by_reason else "")
                + self._legs_status()
                + (f"; {self.swarm.status_line()}" if self.swarm is not None else ""))

    def _legs_status(self) -> str:
        """``; legs ID:k/n ...`` for vehicles on a route of more than one point or on hold."""
        rt = self.fleet.routes
        on = [v for v in self.fleet.by_slot if rt.paused(v.slot)
              or (rt.routes[v.slot] is not None and rt.routes[v.slot].legs > 1)]  # type: ignore[union-attr]
        if not on:
            return ""
        shown = " ".join(f"{v.vid}:{'paused ' if rt.paused(v.slot) else ''}{rt.leg_text(v.slot)}"
                         for v in on[:STATUS_LEGS_MAX])
        more = len(on) - STATUS_LEGS_MAX
        return f"; legs {shown}" + (f" +{more} more" if more > 0 else "")



    # --- What the services see (companion.ports): read-only views and named operations ------

    @property
    def frame(self) -> EnuFrame | None:
        """The shared ENU frame (None: no origin yet)."""
        return self.fleet.frame

    @property
    def shapes(self) -> Shapes | None:
        """The polygons and fence the planner flies (None before the first fix)."""
        return self.planner.shapes if self.planner is not None else None

    def fleet_snapshot(self, now: float) -> FleetSnapshot:
        """Every configured vehicle at ``now`` (copies, made by the fleet)."""
        return self.fleet.status_snapshot(now)

    def deciding(self) -> tuple[frozenset[int], frozenset[int]]:
        """Vehicle ids yielding and escaping as of the last tick."""
        return frozenset(self._prev["yield"]), frozenset(self._prev["escape"])

    def neighbour_positions(self) -> list[tuple[int, Any, bool]]:
        """Swarm neighbours heard over MQTT: (sysid, ENU position, online)."""
        return [] if self.swarm is None else list(self.swarm.table.positions())

    def counters(self, now: float) -> DaemonCounters:
        """The counters at ``now`` for the metrics and the status answer."""
        c, ingress, reasons = self.refused_input()
        by_state = {s.value: 0 for s in LinkState}
        for v in self.fleet.by_slot:
            by_state[v.state.value] += 1
        return DaemonCounters(
            ticks=self.ticks, overruns=self.overruns, tick_s=self.tick_s,
            setpoints_sent=self.setpoints_sent, vehicles_by_state=by_state,
            commanded=int(np.count_nonzero(now - self._commanded_t < 1.0)), frames=c.frames,
            bad_crc=c.bad_crc, unknown_id=c.unknown_id, ingress_dropped=ingress,
            rejected=reasons, swarm=None if self.swarm is None else swarm_counters(self.swarm))

    def find_vehicle(self, key: int) -> Vehicle | None:
        """The vehicle with id ``key``, else the only one with system id ``key``."""
        return self.fleet.vehicles.get(key) or self.fleet.find(None, key)

    def vehicle_ids(self) -> list[int]:
        """Every configured vehicle id, sorted."""
        return sorted(self.fleet.vehicles)

    def paused_vehicles(self) -> list[Vehicle]:
        """The vehicles on hold, in slot order."""
        return [v for v in self.fleet.by_slot if self.fleet.routes.paused(v.slot)]

    def label(self, vid: int | None) -> str:
        """How logs name a vehicle."""
        return self.fleet.label(vid)

    def leg_text(self, v: Vehicle) -> str:
        """``k/n`` of the vehicle's route."""
        return self.fleet.routes.leg_text(v.slot)

    def is_paused(self, v: Vehicle) -> bool:
        """Whether `companion hold` holds it."""
        return self.fleet.routes.paused(v.slot)

    def target_problems(self, points: tuple[RoutePoint, ...]) -> list[str] | None:
        """Why the points cannot be flown now ([] if they can; None: no origin yet)."""
        frame = self.fleet.frame
        return None if frame is None else target_problems(self.cfg, frame, points)

    def resolve(self, point: Point) -> NDArray[np.float64]:
        """A point in ENU metres."""
        assert self.fleet.frame is not None
        out: NDArray[np.float64] = resolve_point(point, self.fleet.frame)
        return out

    def set_route(self, v: Vehicle, points: tuple[RoutePoint, ...], source: str) -> None:
        """Fly ``points`` from the next tick."""
        self.fleet.set_route(v, points, source, self._now)

    def hold(self, v: Vehicle) -> NDArray[np.float64] | None:
        """Hold where the vehicle can stop; that point, or None (nothing done) without a fix."""
        pc = self.cfg.planner
        here = self.fleet.stopping_point(v, pc.max_accel_mps2, pc.safety_lag_s)
        if here is not None:
            self.fleet.routes.pause(v.slot, here, self._now)
        return here

    def resume(self, v: Vehicle) -> None:
        """Continue the held leg."""
        self.fleet.routes.resume(v.slot, self._now)
