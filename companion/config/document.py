"""The whole config file: ``Config`` and its sections read in one pass (``parse_config``,
``load_config``), every problem reported at once."""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from companion.config.daemon import DaemonConfig, read_daemon
from companion.config.geometry import (
    GeometryConfig,
    ObstacleConfig,
    check_geometry,
    geometry_uses_geo,
    read_geometry,
    read_obstacle,
)
from companion.config.planner import PlannerConfig, TrafficConfig, read_adsb, read_planner
from companion.config.points import read_origin
from companion.config.reader import Context, Reader, read_text
from companion.config.sim import (
    AdsbSimConfig,
    SimConfig,
    StubConfig,
    TrafficAircraftConfig,
    read_adsb_sim,
    read_sim,
    read_stub,
    read_traffic_aircraft,
)
from companion.config.status import StatusConfig, read_status
from companion.config.swarm import SwarmConfig, min_cell_size_m, read_swarm
from companion.config.vehicles import LINK_ID_STRIDE, MissionSource, VehicleConfig, link_key, read_vehicle
from companion.errors import ConfigError, ConfigErrors
from companion.geodesy import GeoPoint


@dataclass(frozen=True)
class Config:
    """A whole validated config file."""

    path: str
    origin: GeoPoint | None  # None: the first fix seen becomes the origin
    planner: PlannerConfig
    vehicles: tuple[VehicleConfig, ...]
    obstacles: tuple[ObstacleConfig, ...]
    sim: SimConfig
    daemon: DaemonConfig
    stub: StubConfig
    swarm: SwarmConfig
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    status: StatusConfig = field(default_factory=StatusConfig)
    adsb: TrafficConfig = field(default_factory=TrafficConfig)
    traffic: tuple[TrafficAircraftConfig, ...] = ()
    adsb_sim: AdsbSimConfig = field(default_factory=AdsbSimConfig)

    def vehicle(self, system_id: int) -> VehicleConfig:
        """Return the first vehicle with this system id (KeyError if none)."""
        for v in self.vehicles:
            if v.system_id == system_id:
                return v
        raise KeyError(system_id)

    def vehicle_ids(self) -> tuple[int, ...]:
        """Each vehicle's id, in config order: unique and stable for the life of the config.

        The system id when no system id repeats (every single-link fleet, swarm mode);
        otherwise ``LINK_ID_STRIDE * link index + system id``, the link index counting the
        distinct links in the order they first appear.
        """
        sysids = [v.system_id for v in self.vehicles]
        if len(set(sysids)) == len(sysids):
            return tuple(sysids)
        index: dict[str, int] = {}
        out = []
        for v in self.vehicles:
            k = index.setdefault(link_key(v.link), len(index))
            out.append(LINK_ID_STRIDE * k + v.system_id)
        return tuple(out)


def parse_config(text: str, file: str = "<config>") -> Config:
    """Validate TOML text into a Config; raise ConfigErrors listing every problem found."""
    ctx = Context(file, text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ConfigErrors(
            [ConfigError(file, "", f"not valid TOML: {exc}", int(m.group(1)) if m else None)]
        ) from None
    root = Reader(ctx, data, "")
    origin = read_origin(root.sub("origin"))
    planner = read_planner(root.sub("planner"))
    vehicle_readers = list(root.tables("vehicle"))
    vehicles = [v for v in (read_vehicle(t) for t in vehicle_readers) if v is not None]
    obstacle_readers = list(root.tables("obstacle"))
    obstacles = [o for o in (read_obstacle(t) for t in obstacle_readers) if o is not None]
    fence_text = data.get("fence")
    if isinstance(fence_text, str):  # fence = "autopilot": downloaded from the vehicles
        root.used.add("fence")
        src: MissionSource = "autopilot" if fence_text == "autopilot" else ""
        if not src:
            ctx.error("fence", f'expected a table or "autopilot", got {fence_text!r}')
        geometry = read_geometry(None, obstacle_readers, src)
    else:
        geometry = read_geometry(root.sub("fence"), obstacle_readers)
    sim = read_sim(root.sub("sim"))
    daemon = read_daemon(root.sub("daemon"))
    stub = read_stub(root.sub("stub"))
    swarm = read_swarm(root.sub("swarm"))
    status = read_status(root.sub("status"))
    adsb = read_adsb(root.sub("adsb"))
    traffic = [a for a in (read_traffic_aircraft(t) for t in root.tables("traffic")) if a is not None]
    adsb_sim = read_adsb_sim(root.sub("adsb_sim"))
    root.done()

    # A vehicle is (link, system id): the same system id on two links is two vehicles.
    seen: dict[tuple[str, int], int] = {}
    by_sysid: dict[int, int] = {}
    for i, vr in enumerate(vehicle_readers):
        raw = vr.table.get("system_id")
        if not isinstance(raw, int) or isinstance(raw, bool):
            continue
        sysid = raw
        link = vr.table.get("link", "")
        key = (link_key(link) if isinstance(link, str) else repr(link), sysid)
        if key in seen:
            on = f" on {key[0]}" if key[0] else ""
            ctx.error(
                f"vehicle[{i}].system_id",
                f"duplicate system id {sysid}{on} (also vehicle[{seen[key]}])",
            )
        elif swarm.enabled and sysid in by_sysid:
            ctx.error(
                f"vehicle[{i}].system_id",
                f"duplicate system id {sysid} (also vehicle[{by_sysid[sysid]}]): swarm mode "
                "names vehicles by system id, so they must differ across links too",
            )
        seen.setdefault(key, i)
        by_sysid.setdefault(sysid, i)
    if "vehicle" not in data:
        ctx.error("vehicle", "at least one [[vehicle]] is required")
    if swarm.enabled and swarm.cells and swarm.cell_size_m < min_cell_size_m(planner, swarm):
        ctx.errors.append(ConfigError(
            file, "swarm.cell_size_m",
            f"{swarm.cell_size_m:g} m is smaller than the sensing range plus what two aircraft "
            f"close in state_stale_s ({min_cell_size_m(planner, swarm):g} m = danger_radius_m + "
            "warning_band_m + 2 x max_speed_mps x state_stale_s)",
            ctx.lines.line("swarm.cell_size_m"),
        ))
    if swarm.enabled and origin is None:
        ctx.errors.append(ConfigError(
            file, "origin", "swarm mode needs an explicit origin (lat_deg, lon_deg, alt_m) shared by all",
            ctx.lines.line("swarm.enabled"),
        ))
    geo_used = any(
        p is not None and p.geo is not None
        for v in vehicles
        for p in (v.goal, v.start, *(rp.point for rp in v.route))
    ) or any(o.center.geo is not None for o in obstacles) or geometry_uses_geo(geometry) \
        or any(a.start.geo is not None for a in traffic)
    if geo_used and origin is None:
        ctx.error("origin", "positions given as lat/lon need an explicit origin")
    if not ctx.errors:
        check_geometry(ctx, origin, vehicles, obstacles, geometry, obstacle_readers)
    if ctx.errors:
        raise ConfigErrors(ctx.errors)
    return Config(
        path=file,
        origin=origin,
        planner=planner,
        vehicles=tuple(vehicles),
        obstacles=tuple(obstacles),
        sim=sim,
        daemon=daemon,
        stub=stub,
        swarm=swarm,
        geometry=geometry,
        status=status,
        adsb=adsb,
        traffic=tuple(traffic),
        adsb_sim=adsb_sim,
    )


def load_config(path: str | Path) -> Config:
    """Read and validate a config file; raise ConfigErrors (one line per problem)."""
    p = Path(path)
    return parse_config(read_text(p), str(p))


def load_swarm_section(path: str | Path) -> SwarmConfig:
    """Only the ``[swarm]`` section of a file (a daemon's config, or a ground station's file
    with nothing else): what a client needs to reach the broker. ConfigErrors if it is missing
    or wrong; the rest of the file is not looked at."""
    p = Path(path)
    text = read_text(p)
    ctx = Context(str(p), text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigErrors([ConfigError(str(p), "", f"not valid TOML: {exc}")]) from None
    r = Reader(ctx, data, "").sub("swarm")
    if r is None:
        ctx.error("swarm", "a [swarm] section (broker_host, credentials_file, ...) is required")
    s = read_swarm(r)
    if ctx.errors:
        raise ConfigErrors(ctx.errors)
    return s
