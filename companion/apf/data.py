"""The planner's data: obstacles, one tick's fleet input and output, per-vehicle memory."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.apf.arrays import NO_TARGET, BoolArray, FloatArray, IntArray


@dataclass(frozen=True)
class Obstacles:
    """Circular obstacles: centres (M, 2) in ENU metres and danger radii r_o (M,)."""

    centers: FloatArray
    radii: FloatArray

    @staticmethod
    def none() -> Obstacles:
        """No obstacles."""
        return Obstacles(np.zeros((0, 2)), np.zeros(0))

    def __post_init__(self) -> None:
        c = np.asarray(self.centers, dtype=np.float64).reshape(-1, 2)
        r = np.asarray(self.radii, dtype=np.float64).reshape(-1)
        if c.shape[0] != r.shape[0]:
            raise ValueError("obstacle centres and radii differ in length")
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "radii", r)

    @property
    def m(self) -> int:
        """Number of obstacles."""
        return int(self.radii.shape[0])


@dataclass(frozen=True)
class FleetInput:
    """One tick's view of the fleet (ENU metres and m/s); rows are vehicles."""

    ids: IntArray
    pos: FloatArray
    vel: FloatArray
    goals: FloatArray
    travelled_m: FloatArray
    controllable: BoolArray | None = None  # False: no command, never yields, still repels
    extra_radius_m: FloatArray | None = None  # growth of a stale vehicle's danger radius
    # Seconds the autopilot may fly this tick's command on if it is the last one it hears
    # (GUID_TIMEOUT, COM_OF_LOSS_T): the safety filter keeps room for it. None: 0 for all.
    hold_s: FloatArray | None = None

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.ids.shape[0])


@dataclass(frozen=True)
class PlanOutput:
    """Commanded velocities (N, 3) ENU m/s and the decisions and forces behind them."""

    v_cmd: FloatArray
    arrived: BoolArray
    yielding: BoolArray
    escaping: BoolArray
    f_attract: FloatArray
    f_uav: FloatArray
    f_obstacle: FloatArray
    escape_target: IntArray  # obstacle index, or -2 - j for UAV row j, or -1


@dataclass
class Memory:
    """Per-vehicle state between ticks, rows aligned with ``ids``."""

    ids: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    prev_cmd: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    had_cmd: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    side: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    target: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    arrived: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    window_t0: FloatArray = field(default_factory=lambda: np.zeros(0))
    window_dist: FloatArray = field(default_factory=lambda: np.zeros(0))
    goal: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    # Global guide: the route point aimed at, the route length beyond it, and a re-plan flag.
    wp: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    wp_rest: FloatArray = field(default_factory=lambda: np.zeros(0))
    has_wp: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    need_route: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    settled: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # arrived once
    # Starvation guard (docs/tuning.md, "overdue"): the best remaining distance so far, when it
    # was reached, and the overdue flag with the distance that releases it.
    best_d: FloatArray = field(default_factory=lambda: np.zeros(0))
    best_t: FloatArray = field(default_factory=lambda: np.zeros(0))
    overdue: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    release_d: FloatArray = field(default_factory=lambda: np.zeros(0))
    overdue_t: FloatArray = field(default_factory=lambda: np.zeros(0))  # when it was raised
    exiting: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # a corridor's

    def align(self, ids: IntArray, now: float, goals: FloatArray, d_goal: FloatArray) -> None:
        """Re-key the memory to ``ids``: known vehicles keep their state, new ones start fresh."""
        if self.ids.shape == ids.shape and np.array_equal(self.ids, ids):
            return
        n = ids.shape[0]
        new = Memory(
            ids=ids.copy(),
            prev_cmd=np.zeros((n, 3)),
            had_cmd=np.zeros(n, dtype=bool),
            side=np.zeros(n, dtype=np.int64),
            target=np.full(n, NO_TARGET, dtype=np.int64),
            arrived=np.zeros(n, dtype=bool),
            window_t0=np.full(n, now),
            window_dist=d_goal.copy(),
            goal=goals.copy(),
            wp=np.zeros((n, 2)),
            wp_rest=np.zeros(n),
            has_wp=np.zeros(n, dtype=bool),
            need_route=np.ones(n, dtype=bool),
            settled=np.zeros(n, dtype=bool),
            best_d=d_goal.copy(),
            best_t=np.full(n, now),
            overdue=np.zeros(n, dtype=bool),
            release_d=np.zeros(n),
            overdue_t=np.zeros(n),
            exiting=np.zeros(n, dtype=bool),
        )
        if self.ids.size:
            order = np.argsort(self.ids)
            k = np.searchsorted(self.ids[order], ids)
            k = np.clip(k, 0, self.ids.size - 1)
            found = self.ids[order][k] == ids
            src = order[k[found]]
            for name in ("prev_cmd", "had_cmd", "side", "target", "arrived", "window_t0",
                         "window_dist", "goal", "wp", "wp_rest", "has_wp", "need_route", "settled",
                         "best_d", "best_t", "overdue", "release_d", "overdue_t", "exiting"):
                getattr(new, name)[found] = getattr(self, name)[src]
            # Escape targets that name UAV rows are positional: forget them on re-keying.
            new.target[new.target <= -2] = NO_TARGET
        self.__dict__.update(new.__dict__)
