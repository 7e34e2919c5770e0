"""The daemon's sans-IO core against sitl_stub vehicle cores, bytes in memory, simulated time.

Everything the daemon does per tick (codec, fleet, take-off, planner) meets everything the
stub does per physics step (protocol, readiness, guidance, physics), without sockets and
faster than real time. The paper's figures are flown from the ground (auto take-off) and
judged with ``compute_report`` on the stub side's true positions.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import Config, load_config
from companion.daemon import DaemonCore, Datagram
from companion.demo import decisions_from_flight_log
from companion.flightlog import read_flight_log
from companion.geodesy import EnuFrame
from companion.links import parse_connection_string
from companion.report import Tracks, compute_report
from companion.scenario import scenario_of
from sitl_stub.vehicle import Vehicle
from sitl_stub.world import World

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "config" / "scenarios"
WALL0 = 1.7e9  # signing is off, but the core still asks for a wall clock
RECORD_S = 0.1
SETTLE_S = 1.0  # keep the physics running this long after the daemon is done


def flying_config(path: Path, flight_log: Path) -> Config:
    """A scenario as `companion run` flies it from the ground, with quick stub readiness."""
    cfg = load_config(path)
    return dataclasses.replace(
        cfg,
        daemon=dataclasses.replace(cfg.daemon, auto_takeoff=True, exit_when_arrived=True,
                                   flight_log=str(flight_log)),
        stub=dataclasses.replace(cfg.stub, position_estimate_s=1.0, takeoff_ready_s=2.0),
    )


class Pair:
    """One DaemonCore and the stub's vehicles on one fake clock; ``fly`` runs to completion."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.sc = scenario_of(cfg)
        self.t = 0.0
        self.core = DaemonCore(cfg, wall_clock=lambda: WALL0 + self.t)
        self.world = World(EnuFrame(self.sc.origin), self.sc.starts.copy())
        # As sitl-stub does: vehicles with the same link string share it; the peer key is the
        # link string. The daemon's key for a udpout link is the address it sends to.
        self.on_link: dict[str, list[Vehicle]] = {}
        self.daemon_key: dict[str, Any] = {}
        self.vehicles: list[Vehicle] = []
        for i, vc in enumerate(cfg.vehicles):
            ep = parse_connection_string(vc.link)
            name = str(ep)
            v = Vehicle(vc.system_id, self.world, i, cfg.stub, vc.faults, start_s=0.0)
            self.on_link.setdefault(name, []).append(v)
            self.daemon_key[name] = (ep.host, ep.port)
            self.vehicles.append(v)
        self.world.step(0.0)
        self.datagrams_down = 0
        self.datagrams_up = 0

    def _to_stub(self, out: list[Datagram]) -> None:
        for name, _key, data in out:
            self.datagrams_down += 1
            for v in self.on_link[name]:
                v.receive_bytes(data, self.t, name)
        self._to_daemon()

    def _to_daemon(self) -> None:
        for v in self.vehicles:
            for name, data in v.outgoing():
                self.datagrams_up += 1
                self.core.receive(str(name), self.daemon_key[str(name)], data, self.t)

    def fly(self, limit_s: float) -> Tracks:
        """Run until the daemon is done (every vehicle arrived) or ``limit_s``; true tracks."""
        dt = 1.0 / self.cfg.stub.physics_rate_hz
        tick = 1.0 / self.cfg.planner.tick_rate_hz
        next_tick = next_hb = next_rec = 0.0
        done_at = math.inf
        times: list[float] = []
        samples: list[np.ndarray[Any, Any]] = []
        self.core.open_flight_log()
        k = 0
        while self.t < min(limit_s, done_at + SETTLE_S):
            self.t = k * dt
            k += 1
            self.world.step(self.t)
            for v in self.vehicles:
                v.tick(self.t)
            self._to_daemon()
            if self.t >= next_tick - 1e-9:
                next_tick += tick
                self._to_stub(self.core.tick(self.t))
                if self.core.finished and done_at == math.inf:
                    done_at = self.t
                    self._to_stub(self.core.brake(self.core.recently_commanded(self.t), self.t))
            if self.t >= next_hb - 1e-9:
                next_hb += 1.0
                self._to_stub(self.core.heartbeat(self.t))
            if self.t >= next_rec - 1e-9:
                next_rec += RECORD_S
                times.append(self.t)
                samples.append(self.world.pos.copy())
        self.core.close()
        return Tracks(np.array(times), np.stack(samples), self.sc.ids, self.sc.starts, self.sc.goals)


@dataclasses.dataclass
class Flight:
    """A finished pair flight: the report on the true tracks and the daemon's decisions."""

    report: dict[str, Any]
    pair: Pair
    yielded: list[int]
    escaped: list[int]

    def by_id(self) -> dict[int, dict[str, Any]]:
        return {int(v["id"]): v for v in self.report["vehicles"]}


def fly(name: str, tmp: Path, limit_s: float = 300.0, **planner: Any) -> Flight:
    log = tmp / "flight.jsonl"
    cfg = flying_config(SCEN / name, log)
    if planner:
        cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, **planner))
    pair = Pair(cfg)
    tracks = pair.fly(limit_s)
    rep = compute_report(tracks, pair.cfg.planner, pair.sc.obstacles)
    return Flight(rep, pair, *decisions_from_flight_log(log))


def assert_flown_safely(f: Flight) -> None:
    """Every vehicle reached its goal from the ground, no danger entries, really closed loop."""
    s = f.report["system"]
    pair = f.pair
    assert pair.core.finished, "the daemon never saw every vehicle arrive"
    assert s["all_reached"], f.report["vehicles"]
    assert s["danger_entries"] == 0, s
    # The take-off sequence and setpoints went down, telemetry came up, and every vehicle
    # ended in GUIDED, armed, at its goal's height: the closed loop flew it.
    assert pair.core.setpoints_sent > 100
    for v, goal in zip(pair.vehicles, pair.sc.goals, strict=True):
        assert (v.mode_name, v.armed) == ("GUIDED", True)
        assert abs(pair.world.pos[v.index, 2] - goal[2]) < 2.0


def test_fig4_escapes_the_local_minimum(tmp_path: Path) -> None:
    f = fly("fig4-local-minimum.toml", tmp_path)
    assert_flown_safely(f)
    assert f.escaped == [1]
    # The log names what the vehicle escapes around: the config's obstacle "o1".
    details = {rec["detail"] for rec in read_flight_log(tmp_path / "flight.jsonl")
               if rec.get("type") == "event" and rec.get("event") == "escape"}
    assert details == {"around obstacle o1"}
    assert f.by_id()[1]["min_obstacle_clearance_m"] > 0.0


def test_fig4_without_algorithm2_fails_the_same_judge(tmp_path: Path) -> None:
    # The judge can fail: plain APF stalls in front of the obstacle or enters its disk.
    f = fly("fig4-local-minimum.toml", tmp_path, limit_s=120.0, escape_enabled=False)
    s = f.report["system"]
    assert not f.pair.core.finished
    assert not s["all_reached"] or s["danger_entries"] > 0


def test_fig5_only_the_later_uav_yields_the_other_flies_straight(tmp_path: Path) -> None:
    f = fly("fig5-two-uav.toml", tmp_path)
    assert_flown_safely(f)
    v = f.by_id()
    assert f.yielded == [3]
    assert v[2]["max_cross_track_m"] < 1.0
    assert v[3]["max_cross_track_m"] > 3.0  # it did change course (it passes behind UAV 2)
    assert f.report["system"]["min_separation_m"] > f.pair.cfg.planner.danger_radius_m


def test_fig6_three_uavs_among_obstacles(tmp_path: Path) -> None:
    f = fly("fig6-multi-obstacle.toml", tmp_path)
    assert_flown_safely(f)
    assert len(f.report["vehicles"]) == 3
