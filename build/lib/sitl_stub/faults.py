"""Seeded fault injection for one stub vehicle: link loss, delay, duplicates, cuts, GPS errors.

Every random draw comes from one numpy Generator seeded from (FaultConfig.seed, system id),
so a failing run replays exactly when the same bytes arrive at the same times.
"""

from __future__ import annotations

import heapq
import itertools
import math

import numpy as np
from numpy.typing import NDArray

from companion.config import FaultConfig

FloatArray = NDArray[np.float64]

REORDER_HOLD_S = 0.15  # a reordered packet is held this long, so later ones overtake it
GPS_GLITCH_DURATION_S = 2.0  # a glitch displaces the reported position for this long
EARTH_RADIUS_M = 6378137.0


def fault_rng(seed: int, system_id: int, stream: int) -> np.random.Generator:
    """The Generator of one fault stream (0 inbound, 1 outbound, 2 GPS) of one vehicle."""
    return np.random.default_rng([seed, system_id, stream])


class DelayLine:
    """Packets in one direction: drop, duplicate, delay and reorder them as FaultConfig says."""

    def __init__(self, cfg: FaultConfig, loss_pct: float, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.loss = loss_pct / 100.0
        self.dup = cfg.duplicate_pct / 100.0
        self.reorder = cfg.reorder_pct / 100.0
        self.latency = cfg.latency_ms / 1000.0
        self.jitter = cfg.jitter_ms / 1000.0
        self.rng = rng
        self.active = any(
            (self.loss, self.dup, self.reorder, self.latency, self.jitter, cfg.link_cut_for_s)
        )
        self._heap: list[tuple[float, int, object, bytes]] = []
        self._seq = itertools.count()
        self.dropped = 0

    def cut(self, since_start_s: float) -> bool:
        """True while the configured link cut is in force."""
        c = self.cfg
        return c.link_cut_at_s >= 0.0 and c.link_cut_at_s <= since_start_s < (
            c.link_cut_at_s + c.link_cut_for_s
        )

    def push(self, now_s: float, since_start_s: float, key: object, data: bytes) -> None:
        """Offer one packet for ``key`` (a peer) at ``now_s``; it comes out of ``pop_due``."""
        if self.cut(since_start_s) or (self.loss and self.rng.random() < self.loss):
            self.dropped += 1
            return
        copies = 2 if self.dup and self.rng.random() < self.dup else 1
        for _ in range(copies):
            delay = self.latency
            if self.jitter:
                delay = max(0.0, delay + self.jitter * float(self.rng.standard_normal()))
            if self.reorder and self.rng.random() < self.reorder:
                delay += REORDER_HOLD_S
            heapq.heappush(self._heap, (now_s + delay, next(self._seq), key, data))

    def pop_due(self, now_s: float) -> list[tuple[object, bytes]]:
        """Packets whose delivery time has come, oldest first."""
        out: list[tuple[object, bytes]] = []
        h = self._heap
        while h and h[0][0] <= now_s:
            _, _, key, data = heapq.heappop(h)
            out.append((key, data))
        return out

    def clear(self) -> None:
        """Forget packets in flight (the vehicle rebooted)."""
        self._heap.clear()


class GpsFaults:
    """Reported-position error: white noise of ``gps_noise_m`` sigma plus Poisson glitches."""

    def __init__(self, cfg: FaultConfig, rng: np.random.Generator) -> None:
        self.sigma = cfg.gps_noise_m
        self.rate_per_s = cfg.gps_glitch_per_min / 60.0
        self.glitch_m = cfg.gps_glitch_m
        self.rng = rng
        self.active = self.sigma > 0.0 or self.rate_per_s > 0.0
        self._last_s: float | None = None
        self._glitch_until = -math.inf
        self._glitch: FloatArray = np.zeros(3)
        self.glitches = 0

    def offset(self, now_s: float) -> FloatArray:
        """The ENU error (3,) to add to the true position in a report made at ``now_s``."""
        off = np.zeros(3)
        if self.rate_per_s > 0.0:
            last = now_s if self._last_s is None else self._last_s
            dt = max(0.0, now_s - last)
            if self.rng.random() < 1.0 - math.exp(-self.rate_per_s * dt):
                ang = self.rng.uniform(0.0, 2.0 * math.pi)
                self._glitch = self.glitch_m * np.array([math.cos(ang), math.sin(ang), 0.0])
                self._glitch_until = now_s + GPS_GLITCH_DURATION_S
                self.glitches += 1
            if now_s < self._glitch_until:
                off += self._glitch
        self._last_s = now_s
        if self.sigma > 0.0:
            off += self.sigma * self.rng.standard_normal(3)
        return off


def enu_offset_to_degrees(lat_deg: float, d_east_m: float, d_north_m: float) -> tuple[float, float]:
    """Small ENU offset -> (dlat, dlon) degrees near ``lat_deg`` (metres: exact enough)."""
    dlat = math.degrees(d_north_m / EARTH_RADIUS_M)
    dlon = math.degrees(d_east_m / (EARTH_RADIUS_M * max(math.cos(math.radians(lat_deg)), 1e-9)))
    return dlat, dlon
