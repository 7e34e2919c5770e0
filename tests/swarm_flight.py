"""Swarm flights on real processes: one `sitl-stub` with every vehicle, one `companion run` per
vehicle, all on one real Mosquitto (tests/mosquitto_fixture.py). Used by tests/test_swarm_*.py.
"""

from __future__ import annotations

import asyncio
import signal
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from companion.flightlog import read_flight_log
from sitl_stub.truth import TruthTrack, read_truth_log
from tests.configs import PLANNER, STUB, TomlValue, header, obstacle, udpout, vehicle
from tests.harness import start_daemon, start_stub
from tests.mosquitto_fixture import Mosquitto
from tests.stub_process import free_udp_ports

ROOT = Path(__file__).resolve().parents[1]


def vehicle_block(sysid: int, port: int, v: tuple[Any, Any, float]) -> str:
    (se, sn), (ge, gn), depart = v
    return vehicle(sysid, udpout(port), keys={"depart_after_s": depart},
                   start=(se, sn, 0.0), goal=(ge, gn, 10.0))


def obstacle_blocks(obs: list[tuple[tuple[float, float], float]]) -> str:
    return "".join(obstacle(c, r) for c, r in obs)


class Flight:
    """One stub process with every vehicle, one daemon per vehicle, all on one broker
    (or each on its own of ``brokers``: bridged regional brokers)."""

    def __init__(self, tmp: Path, broker: Mosquitto, vehicles: dict[int, Any],
                 obstacles: list[tuple[tuple[float, float], float]], *,
                 swarm_extra: str = "", planner: Mapping[str, TomlValue] = PLANNER,
                 brokers: Mapping[int, Mosquitto] | None = None) -> None:
        self.tmp = tmp
        self.broker = broker
        self.vehicles = vehicles
        self.obstacles = obstacles
        ports = free_udp_ports(len(vehicles))
        self.port = dict(zip(vehicles, ports, strict=True))
        blocks = {i: vehicle_block(i, self.port[i], v) for i, v in vehicles.items()}
        obs = obstacle_blocks(obstacles)
        (tmp / "stub.toml").write_text(header(planner=planner, stub=STUB) + obs
                                       + "".join(blocks.values()))
        for i in vehicles:
            b = (brokers or {}).get(i, broker)
            head = header(planner=planner, stub=STUB, daemon={
                "auto_takeoff": True, "takeoff_alt_m": 10.0, "flight_log": self.log(i)})
            (tmp / f"d{i}.toml").write_text(head + obs + f"""
[swarm]
enabled = true
broker_host = "127.0.0.1"
broker_port = {b.port}
ca_file = "{b.pki.ca_crt}"
credentials_file = "{b.credentials_file(f'vehicle{i}')}"
swarm_name = "{b.topics.swarm}"
topic_prefix = "{b.topics.prefix}"
{swarm_extra}
""" + blocks[i])
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def log(self, sysid: int) -> Path:
        return self.tmp / f"flight{sysid}.jsonl"

    async def start(self) -> None:
        """The stub (ready: every vehicle announced), then one daemon per vehicle."""
        self.procs["stub"] = await asyncio.to_thread(
            start_stub, self.tmp / "stub.toml", self.tmp / "stub.err", len(self.vehicles),
            truth=self.tmp / "truth.jsonl")
        for i in self.vehicles:
            self.procs[f"d{i}"] = start_daemon(self.tmp / f"d{i}.toml", self.tmp / f"d{i}.err",
                                               cwd=ROOT)

    def events(self, sysid: int, name: str) -> list[dict[str, Any]]:
        p = self.log(sysid)
        if not p.exists():
            return []
        return [r for r in read_flight_log(p) if r.get("event") == name]

    async def until(self, pred: Any, timeout: float, what: str) -> None:
        async with asyncio.timeout(timeout):
            while not pred():
                for name, p in self.procs.items():
                    if p.poll() is not None:
                        raise AssertionError(f"{name} exited {p.returncode}: {self.stderr(name)}")
                await asyncio.sleep(0.2)
        del what

    def stderr(self, name: str) -> str:
        p = self.tmp / f"{name}.err"
        return p.read_text(errors="replace") if p.exists() else ""

    async def stop(self) -> dict[str, int]:
        """SIGTERM all at once, then each one's exit status (SIGKILL after 10 s)."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        codes: dict[str, int] = {}
        for name, p in self.procs.items():
            try:
                codes[name] = await asyncio.to_thread(p.wait, 10)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = await asyncio.to_thread(p.wait)
        return codes

    def all_arrived(self) -> bool:
        return all(self.events(i, "arrived") for i in self.vehicles)

    def truth(self) -> dict[int, TruthTrack]:
        return read_truth_log(self.tmp / "truth.jsonl")
