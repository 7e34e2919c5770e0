"""Sans-IO neighbour table: the other aircraft's last states, as planner rows, and when to brake.

Time is passed in as UTC seconds (the payload's clock). Rules (docs/swarm.md):
- a neighbour farther than ``communication_range_m`` from every own vehicle is left out;
- a state older than ``state_stale_s`` is stale: it still repels, its danger radius grows
  with its age (as the daemon treats its own stale vehicles) and it is never expected to yield;
- no accepted neighbour state for ``brake_after_s`` while an online neighbour was near: brake.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import PlannerConfig, SwarmConfig
from companion.geodesy import EnuFrame, ned_to_enu
from companion.swarm.codec import PresenceChange, VehicleState

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

STALE_RADIUS_CAP_M = 200.0  # same cap as the daemon's stale vehicles (companion.fleet)


@dataclass(frozen=True)
class NeighbourRows:
    """Neighbours as extra planner rows (ENU metres, m/s), in ascending system id."""

    ids: IntArray
    pos: FloatArray
    vel: FloatArray
    goals: FloatArray
    travelled_m: FloatArray
    acts: BoolArray  # fresh and flying: runs its own planner, so Algorithm 1 may let it yield
    extra_radius_m: FloatArray
    stale: BoolArray

    @property
    def n(self) -> int:
        """Number of rows."""
        return int(self.ids.shape[0])


@dataclass
class _Entry:
    state: VehicleState
    pos: FloatArray
    vel: FloatArray
    goal: FloatArray
    rx_utc_s: float
    online: bool = True


class NeighbourTable:
    """The other vehicles' latest accepted states, keyed by system id."""

    def __init__(
        self,
        planner: PlannerConfig,
        swarm: SwarmConfig,
        frame: EnuFrame,
        own_ids: Iterable[int],
        stale_radius_growth_mps: float,
    ) -> None:
        self.planner = planner
        self.swarm = swarm
        self.frame = frame
        self.own_ids = frozenset(own_ids)
        self.growth_mps = stale_radius_growth_mps
        self._entries: dict[int, _Entry] = {}
        self.last_rx_utc_s: float | None = None  # newest accepted neighbour state, our clock
        self.ignored_own = 0

    @property
    def near_m(self) -> float:
        """A neighbour this close is "near": warning ring plus what two vehicles close in brake_after_s."""
        p = self.planner
        return p.danger_radius_m + p.warning_band_m + 2.0 * p.max_speed_mps * self.swarm.brake_after_s

    def __len__(self) -> int:
        return len(self._entries)

    def update(self, s: VehicleState, now_utc_s: float) -> bool:
        """Store an accepted state (one of ours is ignored and counted); True if stored."""
        if s.sysid in self.own_ids:
            # Our own echo from the broker, or a second daemon configured with our sysid.
            self.ignored_own += 1
            return False
        pos = self.frame.from_geodetic(np.array(s.lat_deg), np.array(s.lon_deg), np.array(s.alt_m))
        goal = self.frame.point(s.goal)
        vel = ned_to_enu(np.array(s.vel_ned_mps, dtype=np.float64))
        # A fresh state proves its companion is online again, whatever the retained status said.
        self._entries[s.sysid] = _Entry(s, pos, vel, goal, now_utc_s, online=True)
        self.last_rx_utc_s = now_utc_s
        return True

    def set_presence(self, p: PresenceChange) -> None:
        """Record a retained online/offline (an offline neighbour's silence needs no brake)."""
        e = self._entries.get(p.sysid)
        if e is not None:
            e.online = p.presence == "online"

    def positions(self) -> list[tuple[int, FloatArray, bool]]:
        """Every neighbour heard: (system id, ENU position (3,), online), by system id."""
        return [(k, self._entries[k].pos, self._entries[k].online) for k in sorted(self._entries)]

    def ages(self, now_utc_s: float) -> list[tuple[int, FloatArray, float]]:
        """Every neighbour: (system id, ENU position (3,), age of its state in s)."""
        return [(k, e.pos, max(0.0, now_utc_s - e.state.utc_ms / 1000.0))
                for k, e in sorted(self._entries.items())]

    def forget(self, sysids: Iterable[int]) -> None:
        """Drop neighbours (they left the cells this companion hears)."""
        for k in sysids:
            self._entries.pop(k, None)

    def state(self, sysid: int) -> VehicleState | None:
        """The latest accepted state of a neighbour, if any."""
        e = self._entries.get(sysid)
        return e.state if e is not None else None

    def rows(self, own_pos: FloatArray, now_utc_s: float) -> NeighbourRows:
        """Neighbours within communication range of any own vehicle (own_pos (N, 3) ENU)."""
        es = [self._entries[k] for k in sorted(self._entries)]
        own = np.asarray(own_pos, dtype=np.float64).reshape(-1, 3)
        if not es or own.shape[0] == 0:
            return _empty()
        pos = np.stack([e.pos for e in es])
        dist = _min_horizontal_distance(pos, own)
        keep = dist <= self.planner.communication_range_m
        es = [e for e, k in zip(es, keep, strict=True) if k]
        if not es:
            return _empty()
        age = np.array([max(0.0, now_utc_s - e.state.utc_ms / 1000.0) for e in es])
        stale = age > self.swarm.state_stale_s
        extra = np.where(stale, np.minimum(self.growth_mps * age, STALE_RADIUS_CAP_M), 0.0)
        flying = np.array([e.state.status == "flying" for e in es], dtype=bool)
        return NeighbourRows(
            ids=np.array([e.state.sysid for e in es], dtype=np.int64),
            pos=pos[keep],
            vel=np.stack([e.vel for e in es]),
            goals=np.stack([e.goal for e in es]),
            travelled_m=np.array([e.state.travelled_m for e in es]),
            acts=flying & ~stale,
            extra_radius_m=extra,
            stale=stale,
        )

    def brake(self, own_pos: FloatArray, now_utc_s: float) -> BoolArray:
        """Per own vehicle: True to brake and hold (no neighbour state lately while one is near)."""
        own = np.asarray(own_pos, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(own.shape[0], dtype=bool)
        if not self.swarm.brake_enabled or self.last_rx_utc_s is None or own.shape[0] == 0:
            return out
        if now_utc_s - self.last_rx_utc_s <= self.swarm.brake_after_s:
            return out
        online = [e for e in self._entries.values() if e.online]
        if not online:
            return out
        pos = np.stack([e.pos for e in online])
        d = np.hypot(own[:, None, 0] - pos[None, :, 0], own[:, None, 1] - pos[None, :, 1])
        out = np.asarray(np.any(d <= self.near_m, axis=1), dtype=bool)
        return out


def _min_horizontal_distance(pos: FloatArray, own: FloatArray) -> FloatArray:
    d = np.hypot(pos[:, None, 0] - own[None, :, 0], pos[:, None, 1] - own[None, :, 1])
    out: FloatArray = d.min(axis=1)
    return out


def _empty() -> NeighbourRows:
    z = np.zeros((0, 3))
    return NeighbourRows(
        ids=np.zeros(0, dtype=np.int64), pos=z, vel=z.copy(), goals=z.copy(),
        travelled_m=np.zeros(0), acts=np.zeros(0, dtype=bool), extra_radius_m=np.zeros(0),
        stale=np.zeros(0, dtype=bool),
    )
