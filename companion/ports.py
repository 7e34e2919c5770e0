"""The seams between the daemon core and the services around it: what each service may use.

The status surfaces (companion.status) read the core through ``StatusSource`` and the metrics
through ``MetricsSource``; the re-tasking commands (companion.mission.commands, also on the
MQTT command topics) act through ``RetaskPort``. ``DaemonCore`` implements all three; a
service never holds the core itself, so a change inside the core that keeps these contracts
cannot break the live map, the metrics or re-tasking. See docs/architecture.md.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from companion.config import Config, Point, RoutePoint
from companion.fleet import FleetSnapshot, Vehicle
from companion.geodesy import EnuFrame
from companion.geometry.shapes import Shapes
from companion.traffic import TrafficTracker

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SwarmCounters:
    """The MQTT swarm's figures at one moment (companion.swarm.node)."""

    connected: bool
    neighbours: int
    braking: int
    published: int
    dropped: int
    accepted: int
    rejected: dict[str, int]
    commands_answered: int | None  # None: no command topics
    commands_rejected: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class DaemonCounters:
    """The core's counters at one moment, for the metrics and the status answer."""

    ticks: int
    overruns: int
    tick_s: Sequence[float]  # compute time of the latest ticks, oldest first (read-only view)
    setpoints_sent: int
    vehicles_by_state: dict[str, int]  # LinkState value -> configured vehicles in it
    commanded: int  # vehicles that got a setpoint in the last second
    frames: int  # MAVLink frames parsed
    bad_crc: int
    unknown_id: int
    ingress_dropped: int  # datagrams over the ingress budget
    rejected: Counter[str]  # input refused, by reason (signing included)
    swarm: SwarmCounters | None


class StatusSource(Protocol):
    """What `companion status`, the live map and the safety sampler read, between ticks."""

    @property
    def cfg(self) -> Config: ...

    @property
    def traffic(self) -> TrafficTracker: ...

    @property
    def setpoints_by_slot(self) -> NDArray[np.int64]: ...

    @property
    def frame(self) -> EnuFrame | None:
        """The shared ENU frame (None: no origin yet)."""

    @property
    def shapes(self) -> Shapes | None:
        """The polygons and fence the planner flies (None before the first fix)."""

    def fleet_snapshot(self, now: float) -> FleetSnapshot:
        """Every configured vehicle at ``now`` (copies)."""

    def deciding(self) -> tuple[frozenset[int], frozenset[int]]:
        """Vehicle ids yielding and escaping as of the last tick."""

    def neighbour_positions(self) -> list[tuple[int, Any, bool]]:
        """Swarm neighbours heard over MQTT: (sysid, ENU position, online); [] without a swarm."""

    def status_line(self) -> str:
        """The STATUS= text."""


class MetricsSource(Protocol):
    """What the Prometheus collector reads at scrape time."""

    def counters(self, now: float) -> DaemonCounters:
        """The counters at ``now``."""


class RetaskPort(Protocol):
    """The named operations the re-tasking commands may use; everything else stays inside."""

    def find_vehicle(self, key: int) -> Vehicle | None:
        """The vehicle with id ``key``, else the only one with system id ``key``."""

    def vehicle_ids(self) -> list[int]:
        """Every configured vehicle id, sorted."""

    def paused_vehicles(self) -> list[Vehicle]:
        """The vehicles on hold, in slot order."""

    def label(self, vid: int | None) -> str:
        """How logs name a vehicle."""

    def leg_text(self, v: Vehicle) -> str:
        """``k/n`` of the vehicle's route."""

    def is_paused(self, v: Vehicle) -> bool:
        """Whether `companion hold` holds it."""

    def target_problems(self, points: tuple[RoutePoint, ...]) -> list[str] | None:
        """Why the points cannot be flown (inside an obstacle, outside the fence, ...): [] if
        they can; None while there is no origin yet."""

    def resolve(self, point: Point) -> FloatArray:
        """A point in ENU metres (an origin is known: target_problems said so)."""

    def set_route(self, v: Vehicle, points: tuple[RoutePoint, ...], source: str) -> None:
        """Fly ``points`` from the next tick (``source``: "goto", "route")."""

    def hold(self, v: Vehicle) -> FloatArray | None:
        """Hold where the vehicle can stop; that point, or None (nothing done) without a fix."""

    def resume(self, v: Vehicle) -> None:
        """Continue the held leg."""

    def record_event(self, vid: int | None, event: str, detail: Any) -> None:
        """One log line and one flight-log event."""


class CoreView(StatusSource, MetricsSource, Protocol):
    """Both read-only views: what companion.status.service is given."""
