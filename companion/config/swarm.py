"""[swarm]: the MQTT swarm mode (broker, credentials, topics, staleness)."""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

from companion.config.planner import PlannerConfig
from companion.config.reader import Reader


@dataclass(frozen=True)
class SwarmConfig:
    """Swarm mode: one daemon per aircraft sharing state through an MQTT broker."""

    enabled: bool = False
    broker_host: str = "127.0.0.1"
    broker_port: int = 8883
    tls: bool = True
    ca_file: str = ""
    cert_file: str = ""
    key_file: str = ""
    credentials_file: str = ""
    swarm_name: str = "default"
    topic_prefix: str = "companion"
    state_stale_s: float = 2.0
    max_clock_skew_s: float = 2.0
    brake_after_s: float = 3.0  # no neighbour state for this long while near: brake and hold
    brake_enabled: bool = True
    # Spatial sharding (docs/swarm.md, "Cells"): every aircraft of a swarm must agree on both.
    cells: bool = False  # state on per-cell topics, subscriptions follow the aircraft
    cell_size_m: float = 200.0  # square cells of the shared ENU frame; >= min_cell_size_m


def min_cell_size_m(planner: PlannerConfig, swarm: SwarmConfig) -> float:
    """Smallest safe cell: sensing range r_u + s plus what two aircraft close in state_stale_s."""
    return (planner.danger_radius_m + planner.warning_band_m
            + 2.0 * planner.max_speed_mps * swarm.state_stale_s)


def read_swarm(r: Reader | None) -> SwarmConfig:
    d = SwarmConfig()
    if r is None:
        return d
    s = SwarmConfig(
        enabled=r.boolean("enabled", d.enabled),
        broker_host=r.string("broker_host", d.broker_host),
        broker_port=r.integer("broker_port", d.broker_port, lo=1, hi=65535),
        tls=r.boolean("tls", d.tls),
        ca_file=r.string("ca_file", d.ca_file),
        cert_file=r.string("cert_file", d.cert_file),
        key_file=r.string("key_file", d.key_file),
        credentials_file=r.string("credentials_file", d.credentials_file),
        swarm_name=r.string("swarm_name", d.swarm_name),
        topic_prefix=r.string("topic_prefix", d.topic_prefix),
        state_stale_s=r.number("state_stale_s", d.state_stale_s, lo=0.0, lo_open=True),
        max_clock_skew_s=r.number("max_clock_skew_s", d.max_clock_skew_s, lo=0.0, lo_open=True),
        brake_after_s=r.number("brake_after_s", d.brake_after_s, lo=0.0, lo_open=True),
        brake_enabled=r.boolean("brake_enabled", d.brake_enabled),
        cells=r.boolean("cells", d.cells),
        cell_size_m=r.number("cell_size_m", d.cell_size_m, lo=0.0, lo_open=True, hi=1e6),
    )
    for name, value in (("swarm_name", s.swarm_name), ("topic_prefix", s.topic_prefix)):
        if not re.fullmatch(r"[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*", value):
            r.error(name, f"expected letters, digits, '_', '-' (and '/'), got {value!r}")
    r.done()
    return s


def is_loopback(host: str) -> bool:
    """True for a host name or address that only this machine can reach."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
