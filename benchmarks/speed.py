"""Speed: planner tick against ORCA's doStep on the same positions; MAVLink codec throughput.

The planner and ORCA are timed in the same process, one after the other, on the fleets of
``bench_planner.make_fleet`` (N vehicles, N obstacles, about four neighbours each), so the
ratio does not depend on what else the machine is doing between runs.
"""

from __future__ import annotations

import importlib
import itertools
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks import orca
from benchmarks.bench_planner import TICK_S, WARMUP_TICKS, advance, make_fleet
from companion.config import PlannerConfig
from companion.planner import Planner, attraction

# ORCA's obstacle tree build grows about quadratically with vertices (14 s for 1000 16-gons
# here): the speed run uses squares around the danger disks, the cheapest polygon for ORCA too.
SPEED_POLYGON_SIDES = 4
MAV_MESSAGES = 2000
SPEED_ROUNDS = 3  # tick-time medians per size and side; the best is reported


def _median_ms(fn: Callable[[], None], ticks: int, before: Callable[[], None] | None = None) -> float:
    samples = []
    for k in range(WARMUP_TICKS + ticks):
        if before is not None:
            before()
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        if k >= WARMUP_TICKS:
            samples.append(dt * 1e3)
    return round(statistics.median(samples), 4)


def _ticks_for(n: int, ticks: int) -> int:
    # Fewer repetitions at the large sizes: each takes tens of milliseconds and the median is stable.
    return max(5, min(ticks, 50_000 // max(n, 1)))


Timer = Callable[[int], float]  # ticks -> median ms


def planner_timer(n: int) -> Timer:
    """A timer of Planner.step on the N-vehicle, N-obstacle fleet (median ms over ``ticks``)."""
    fleet, obstacles = make_fleet(n)
    planner = Planner(PlannerConfig(), obstacles)
    # The fleet flies on between ticks, so the planner pays for its neighbour searches.
    frames = (advance(fleet, k) for k in itertools.count())
    current = [fleet]

    def move() -> None:
        current[0] = next(frames)

    def tick() -> None:
        planner.step(current[0], TICK_S)

    return lambda ticks: _median_ms(tick, ticks, before=move)


def planner_tick_ms(n: int, ticks: int) -> float:
    """Median wall time of one Planner.step for the N-vehicle, N-obstacle fleet, in ms."""
    return planner_timer(n)(_ticks_for(n, ticks))


def orca_timer(n: int) -> Timer | None:
    """A timer of RVO2 doStep on the same fleet (positions reset before each step), or None."""
    rvo = orca.load_pyrvo()
    if rvo is None:
        return None
    cfg = PlannerConfig()
    fleet, obstacles = make_fleet(n)
    params = orca.OrcaParams()
    sim = rvo.RVOSimulator(0.1, cfg.danger_radius_m + cfg.warning_band_m, params.max_neighbors,
                           params.time_horizon_s, params.time_horizon_obst_s,
                           cfg.danger_radius_m / 2 + params.uav_margin_m, cfg.max_speed_mps)
    p, v = fleet.pos[:, :2], fleet.vel[:, :2]
    pref = attraction(cfg, p, fleet.goals[:, :2])
    for i in range(n):
        sim.add_agent([float(p[i, 0]), float(p[i, 1])])
        sim.set_agent_pref_velocity(i, [float(pref[i, 0]), float(pref[i, 1])])
    for c, r in zip(obstacles.centers, obstacles.radii, strict=True):
        sim.add_obstacle(orca.polygon(c, float(r), SPEED_POLYGON_SIDES))
    sim.process_obstacles()

    pl = [[float(x), float(y)] for x, y in p]
    vl = [[float(x), float(y)] for x, y in v]

    def reset() -> None:
        for i in range(n):
            sim.set_agent_position(i, pl[i])
            sim.set_agent_velocity(i, vl[i])

    return lambda ticks: _median_ms(sim.do_step, ticks, before=reset)


def orca_step_ms(n: int, ticks: int) -> float | None:
    """Median wall time of RVO2 doStep on the same fleet, in ms (None without pyrvo)."""
    timer = orca_timer(n)
    return None if timer is None else timer(_ticks_for(n, ticks))


def tick_times(sizes: list[int], ticks: int) -> tuple[dict[str, float], dict[str, float | None]]:
    """``planner_tick_ms`` and ``orca_step_ms`` keyed by N as a string.

    Each is the best of SPEED_ROUNDS medians, the planner and ORCA taking turns, so that a
    moment of contention on a shared machine does not decide the ratio.
    """
    ours: dict[str, float] = {}
    theirs: dict[str, float | None] = {}
    for n in sizes:
        k = _ticks_for(n, ticks)
        tp, to = planner_timer(n), orca_timer(n)
        mine, other = [], []
        for _ in range(SPEED_ROUNDS):
            mine.append(tp(k))
            if to is not None:
                other.append(to(k))
        ours[str(n)] = min(mine)
        theirs[str(n)] = min(other) if other else None
    return ours, theirs


GUIDE_TICKS = 300  # ticks of the guide run: long enough at N = 1000 to finish its graph


def guide_times(n: int, ticks: int = GUIDE_TICKS) -> dict[str, float | int]:
    """Planner.update_guide beside the tick on the N-vehicle, N-obstacle fleet flying on.

    Returns the first call (it prepares the free region), the median, p99 and max of the rest
    in ms, the tick at which the first route was planned and the routes held at the end.
    """
    fleet, obstacles = make_fleet(n)
    planner = Planner(PlannerConfig(), obstacles)
    samples: list[float] = []
    first_route = -1
    for k in range(ticks):
        planner.step(advance(fleet, k), TICK_S)
        t0 = time.perf_counter()
        planned = planner.update_guide()
        samples.append((time.perf_counter() - t0) * 1e3)
        if planned and first_route < 0:
            first_route = k
    rest = sorted(samples[1:])
    return {
        "first_call_ms": round(samples[0], 2),
        "median_ms": round(statistics.median(rest), 3),
        "p99_ms": round(rest[min(len(rest) - 1, int(0.99 * len(rest)))], 2),
        "max_ms": round(rest[-1], 2),
        "first_route_tick": first_route,
        "routes_held": planner.routes_held,
        "ticks": ticks,
    }


# -- MAVLink ---------------------------------------------------------------------------------


DATAGRAM_BYTES = 1200  # a telemetry datagram's size on the link


def _pymavlink() -> Any:
    return importlib.import_module("pymavlink.dialects.v20.common")


def _position_stream(mav_mod: Any, count: int) -> bytes:
    """``count`` GLOBAL_POSITION_INT frames from ten vehicles, as a telemetry link carries them."""
    rng = np.random.default_rng(7)
    out = bytearray()
    senders = [mav_mod.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, 11)]
    for k in range(count):
        mav = senders[k % 10]
        msg = mav.global_position_int_encode(
            k * 100, int(-353632610 + rng.integers(-1000, 1000)), int(1491652300 + rng.integers(-1000, 1000)),
            604000, 20000, int(rng.integers(-1000, 1000)), int(rng.integers(-1000, 1000)), 0, 9000)
        out += msg.pack(mav)
    return bytes(out)


def _rate(fn: Callable[[], int], repeat: int = 3) -> float:
    """Messages per second of ``fn`` (which returns how many it handled): best of ``repeat``."""
    best = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        k = fn()
        best = max(best, k / max(time.perf_counter() - t0, 1e-12))
    return round(best, 1)


def _ours() -> Any | None:
    """The project's link-layer codec module (``companion.mavlink``), or None if absent."""
    try:
        return importlib.import_module("companion.mavlink")
    except ImportError:
        return None


def mavlink_throughput(count: int = MAV_MESSAGES) -> dict[str, Any]:
    """Decode and encode rates (messages/s) of bare pymavlink and of ours, and the overhead ratios."""
    m = _pymavlink()
    data = _position_stream(m, count)

    def bare_decode() -> int:
        mav = m.MAVLink(None)
        msgs = mav.parse_buffer(data) or []
        return len(msgs)

    def bare_encode() -> int:
        mav = m.MAVLink(None, srcSystem=255, srcComponent=190)
        for k in range(count):
            # Velocity-only setpoint in LOCAL_NED: type_mask ignores position, accel and yaw.
            mav.set_position_target_local_ned_encode(
                k, 1 + k % 10, 1, 1, 0b0000_1101_1100_0111, 0.0, 0.0, 0.0,
                5.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
        return count

    out: dict[str, Any] = {
        "messages": count,
        "pymavlink_decode_msgs_per_s": _rate(bare_decode),
        "pymavlink_encode_msgs_per_s": _rate(bare_encode),
        "ours_decode_msgs_per_s": None,
        "ours_encode_msgs_per_s": None,
        "decode_overhead_ratio": None,
        "encode_overhead_ratio": None,
    }
    ours = _ours()
    if ours is None:
        return out
    peer_cls = ours.MavlinkPeer  # the daemon's sans-IO codec: frame splitter + pymavlink

    # Fed as datagrams (the splitter caps what it buffers); every frame here is one the daemon
    # wants, so none is skipped by the header peek.
    chunks = [data[i : i + DATAGRAM_BYTES] for i in range(0, len(data), DATAGRAM_BYTES)]

    def our_decode() -> int:
        peer = peer_cls(255, 190)
        return sum(len(peer.receive(c)) for c in chunks)

    def our_encode() -> int:
        c = peer_cls(255, 190)
        for k in range(count):
            c.velocity_setpoint(1 + k % 10, 1, k, (5.0, -2.0, 0.0))
        return count

    dec, enc = _rate(our_decode), _rate(our_encode)
    out["ours_decode_msgs_per_s"] = dec
    out["ours_encode_msgs_per_s"] = enc
    # Overhead = our time per message over pymavlink's (1.0: no overhead).
    out["decode_overhead_ratio"] = round(out["pymavlink_decode_msgs_per_s"] / dec, 3) if dec else None
    out["encode_overhead_ratio"] = round(out["pymavlink_encode_msgs_per_s"] / enc, 3) if enc else None
    return out
