"""[daemon]: the service's own settings (setpoints, timeouts, take-off, logs, state)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from companion.config.reader import Reader
from companion.config.vehicles import UnsupportedItems

SetpointMask = Literal["velocity", "velocity+yaw"]
ArrivalAction = Literal["hold", "land", "rtl"]


@dataclass(frozen=True)
class DaemonConfig:
    """`companion run`: setpoint form, arrival action, link health timeouts, logs."""

    setpoint_mask: SetpointMask = "velocity"
    on_arrival: ArrivalAction = "hold"
    auto_takeoff: bool = False  # simulation and demos only: GUIDED, arm, take off, fly
    # Switch off on each PX4 link the default streams the daemon never reads (fleet.py
    # PX4_QUIET_IDS); false if other software on that link needs them.
    quiet_streams: bool = True
    takeoff_alt_m: float = 20.0
    heartbeat_timeout_s: float = 3.0
    position_stale_s: float = 1.0
    position_lost_s: float = 5.0
    stale_radius_growth_mps: float = 10.0  # a stale vehicle's danger radius grows this fast
    flight_log: str = ""  # JSON Lines; empty: none
    state_dir: str = ""  # travelled distance survives restarts here; empty: none
    exit_when_arrived: bool = False  # demos: exit 0 once every vehicle has arrived
    control_socket: str = ""  # Unix socket of `companion status`; "": the default (control.py)
    # A downloaded mission item the daemon cannot fly: reported once, then skipped, or the
    # whole mission refused (the vehicle keeps its previous target).
    mission_unsupported: UnsupportedItems = "skip"


def read_daemon(r: Reader | None) -> DaemonConfig:
    d = DaemonConfig()
    if r is None:
        return d
    c = DaemonConfig(
        setpoint_mask=r.choice("setpoint_mask", d.setpoint_mask, ("velocity", "velocity+yaw")),
        on_arrival=r.choice("on_arrival", d.on_arrival, ("hold", "land", "rtl")),
        auto_takeoff=r.boolean("auto_takeoff", d.auto_takeoff),
        quiet_streams=r.boolean("quiet_streams", d.quiet_streams),
        takeoff_alt_m=r.number("takeoff_alt_m", d.takeoff_alt_m, lo=1.0, hi=1000.0),
        heartbeat_timeout_s=r.number("heartbeat_timeout_s", d.heartbeat_timeout_s, lo=0.0, lo_open=True),
        position_stale_s=r.number("position_stale_s", d.position_stale_s, lo=0.0, lo_open=True),
        position_lost_s=r.number("position_lost_s", d.position_lost_s, lo=0.0, lo_open=True),
        stale_radius_growth_mps=r.number(
            "stale_radius_growth_mps", d.stale_radius_growth_mps, lo=0.0
        ),
        flight_log=r.string("flight_log", d.flight_log),
        state_dir=r.string("state_dir", d.state_dir),
        exit_when_arrived=r.boolean("exit_when_arrived", d.exit_when_arrived),
        control_socket=r.string("control_socket", d.control_socket),
        mission_unsupported=r.choice("mission_unsupported", d.mission_unsupported,
                                     ("skip", "refuse")),
    )
    if c.position_lost_s < c.position_stale_s:
        r.error("position_lost_s", f"expected >= position_stale_s ({c.position_stale_s:g})")
    r.done()
    return c
