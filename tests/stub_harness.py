"""A sans-IO harness for sitl_stub.vehicle: literal pymavlink bytes in, decoded messages out."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import FaultConfig, GeoPoint, StubConfig
from companion.geodesy import EnuFrame
from sitl_stub.vehicle import Personality, Vehicle
from sitl_stub.world import World

HOME = GeoPoint(-35.363261, 149.165230, 584.0)
DT = 0.02
# ArduPilot tests here read telemetry without asking for it: the stub's "minimal" streams.
FAST = StubConfig(position_estimate_s=1.0, takeoff_ready_s=2.0, disarm_without_takeoff_s=10.0,
                  ardupilot_stream="minimal")


class Gcs:
    """One peer: its own pymavlink codec, the bytes it got, and helpers to talk to vehicles."""

    def __init__(self, h: Harness, key: str, sysid: int = 255, key_bytes: bytes | None = None):
        self.h = h
        self.key = key
        self.tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.rx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.rx.robust_parsing = True
        if key_bytes is not None:
            for m in (self.tx, self.rx):
                m.signing.secret_key = key_bytes
                m.signing.link_id = 7
                m.signing.timestamp = int((h.wall0 - 1420070400.0) * 1e5)
            self.tx.signing.sign_outgoing = True
        self.inbox: list[Any] = []
        self.rx_bytes = 0  # every byte the vehicles sent to this peer
        self.byte_by_byte = False

    def pack(self, msg: Any) -> bytes:
        data: bytes = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) & 0xFF
        return data

    def send(self, msg: Any, vehicle: int = 0) -> None:
        data = self.pack(msg)
        v = self.h.vehicles[vehicle]
        if self.byte_by_byte:
            for k in range(len(data)):
                v.receive_bytes(data[k : k + 1], self.h.t, self.key)
        else:
            v.receive_bytes(data, self.h.t, self.key)
        self.h.collect()

    def take(self, kind: str | None = None) -> list[Any]:
        """Messages received so far (of one type), removed from the inbox."""
        keep: list[Any] = []
        out: list[Any] = []
        for m in self.inbox:
            (out if kind is None or m.get_type() == kind else keep).append(m)
        self.inbox = keep
        return out

    def command(self, cmd: int, *params: float, target: int = 1, vehicle: int = 0) -> int | None:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.take("COMMAND_ACK")
        self.send(self.tx.command_long_encode(target, 1, cmd, 0, *p), vehicle)
        acks = [a for a in self.take("COMMAND_ACK") if a.command == cmd]
        return int(acks[-1].result) if acks else None

    def command_int(self, cmd: int, frame: int, *params: float, x: int = 0, y: int = 0,
                    z: float = 0.0, target: int = 1, vehicle: int = 0) -> int | None:
        p = [*params, *([0.0] * (4 - len(params)))]
        self.take("COMMAND_ACK")
        self.send(self.tx.command_int_encode(target, 1, frame, cmd, 0, 0, *p, x, y, z), vehicle)
        acks = [a for a in self.take("COMMAND_ACK") if a.command == cmd]
        return int(acks[-1].result) if acks else None

    def rates(self, seconds: float) -> dict[str, float]:
        """Messages per second of each type over the next ``seconds``."""
        self.take()
        self.h.run(seconds)
        counts: dict[str, float] = {}
        for m in self.take():
            counts[m.get_type()] = counts.get(m.get_type(), 0.0) + 1.0 / seconds
        return counts

    def velocity(self, vn: float, ve: float, vd: float = 0.0, *, mask: int = 3527,
                 frame: int = mavlink.MAV_FRAME_LOCAL_NED, target: int = 1,
                 vehicle: int = 0, yaw: float = 0.0) -> None:
        self.send(self.tx.set_position_target_local_ned_encode(
            0, target, 1, frame, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, yaw, 0), vehicle)


class Harness:
    """N vehicles in one World on a fake clock; ``run`` steps physics then ticks like the server."""

    def __init__(
        self,
        n: int = 1,
        stub: StubConfig = FAST,
        faults: FaultConfig | None = None,
        personality: Personality | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.t = 100.0  # an arbitrary monotonic clock
        self.wall0 = 1.7e9
        starts = np.array([[5.0 * k, 0.0, 0.0] for k in range(n)])
        self.world = World(EnuFrame(HOME), starts)
        self.vehicles = [
            Vehicle(k + 1, self.world, k, stub, faults, start_s=self.t, personality=personality,
                    signing_key=signing_key, wall_clock_offset_s=self.wall0 - self.t)
            for k in range(n)
        ]
        self.gcs: dict[str, Gcs] = {}
        self.world.step(self.t)

    def peer(self, key: str = "gcs", **kw: Any) -> Gcs:
        g = Gcs(self, key, **kw)
        self.gcs[key] = g
        for v in self.vehicles:
            v.add_peer(key)
        return g

    def collect(self) -> None:
        for v in self.vehicles:
            for key, data in v.outgoing():
                g = self.gcs.get(str(key))
                if g is not None:
                    g.rx_bytes += len(data)
                    g.inbox.extend(g.rx.parse_buffer(data) or [])

    def run(self, seconds: float, every: float = math.inf, action: Any = None) -> None:
        """Advance ``seconds`` at the physics step, calling ``action()`` every ``every`` s."""
        end = self.t + seconds
        next_action = self.t
        while self.t < end - 1e-9:
            if action is not None and self.t >= next_action - 1e-9:
                action()
                next_action += every
            self.t += DT
            self.world.step(self.t)
            for v in self.vehicles:
                v.tick(self.t)
            self.collect()

    def speed(self, i: int = 0) -> float:
        v = self.world.vel[i]
        return float(math.hypot(v[0], v[1]))


def fly_to_hover(h: Harness, g: Gcs, alt: float = 5.0) -> None:
    """GUIDED, arm and take off (ArduPilot personality, FAST timings) and settle in hover."""
    assert g.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == 0
    h.run(FAST.takeoff_ready_s + 0.1)
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert g.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == 0
    h.run(alt / 2.0 + 4.0)
