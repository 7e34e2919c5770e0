"""TOML config, validated once at start into frozen dataclasses (units in the key names)."""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import re
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

from companion.errors import ConfigError, ConfigErrors
from companion.links import parse_connection_string

T = TypeVar("T")

ObstacleForm = Literal["clearance", "paper"]
UavRepulsionForm = Literal["corrected", "paper"]
YieldRule = Literal["shorter-path", "symmetric"]
SetpointMask = Literal["velocity", "velocity+yaw"]
ArrivalAction = Literal["hold", "land", "rtl"]
AutopilotKind = Literal["ardupilot", "px4"]
TrafficAction = Literal["descend", "hold"]


@dataclass(frozen=True)
class GeoPoint:
    """A WGS-84 point: latitude and longitude in degrees, altitude in metres above MSL."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class Point:
    """A position given either in ENU metres from the origin or as a geodetic point."""

    enu: tuple[float, float, float] | None = None
    geo: GeoPoint | None = None


@dataclass(frozen=True)
class PlannerConfig:
    """Every planner parameter of the spec; defaults are the paper's Table 1 where it has one."""

    danger_radius_m: float = 15.0  # r_u
    warning_band_m: float = 100.0  # s: warning ring r_u < d <= r_u + s
    obstacle_warning_band_m: float = 50.0  # t: warning ring r_o < d <= r_o + t
    goal_radius_m: float = 50.0  # r_g
    min_speed_mps: float = 5.0  # v_min
    max_speed_mps: float = 10.0  # v_max
    max_accel_mps2: float = 3.0  # a
    max_turn_deg: float = 30.0  # phi, per second of flight
    brake_angle_deg: float = 60.0  # resultant this far off the heading: v_min released, brake
    attraction_gain_per_s: float = 0.2  # k_a; k_a * r_g = v_max asks for cruise far away
    uav_repulsion_gain_m2ps: float = 30.0  # k_r of [5]-[6] (corrected form)
    obstacle_repulsion_gain_m4ps: float = 20000.0  # k_r of [7]-[8]
    max_repulsion_mps: float = 100.0  # cap inside a danger radius: never NaN or infinite
    obstacle_form: ObstacleForm = "clearance"
    uav_repulsion_form: UavRepulsionForm = "corrected"  # [5]-[6] as Stipanovic, or as printed
    yield_rule: YieldRule = "shorter-path"
    yield_tie_m: float = 1.0  # |s_i - s_j| below this is a tie: the lower system id yields
    mutual_yield_distance_m: float = 30.0  # below this both UAVs yield (0 disables)
    mutual_yield_time_s: float = 4.0  # closest approach inside r_u sooner than this: both yield
    goal_fade: bool = True  # repulsion fades near the own goal (not when tight)
    obstacle_priority: bool = True  # no UAV push towards the nearest obstacle
    floor_in_free_flight_only: bool = True  # v_min only while nothing repels
    predictive_repulsion: bool = True  # push along the predicted miss vector, not the line now
    safety_filter: bool = True  # speed along the heading capped by the stopping distance
    safety_non_yielders: bool = True  # the filter holds non-yielders to the stopping room too
    safety_slide: bool = True  # the filter trims only the closing part: blocked UAVs slide aside
    safety_decel_mps2: float = 1.5  # braking assumed by the filter (below a: the vehicle lags)
    safety_margin_m: float = 3.0  # the filter stops this far outside a danger radius
    safety_lag_s: float = 1.0  # response lag of the vehicle's velocity loop the filter allows for
    escape_enabled: bool = True  # Algorithm 2
    escape_tolerance_deg: float = 20.0  # f_a and f_o opposite within this of 180 deg
    escape_min_resultant_mps: float = 0.5  # a resultant this small is a stall
    stall_window_s: float = 5.0
    stall_min_progress_m: float = 2.0
    arrival_tolerance_m: float = 2.0
    communication_range_m: float = 2000.0
    turn_energy_weight_m_per_rad: float = 1.0  # w of the energy E = path + w * turn
    vertical_gain_per_s: float = 0.5  # altitude hold towards the goal's altitude
    max_climb_mps: float = 2.0
    tick_rate_hz: float = 10.0
    # Global guide and goal settling (docs/tuning.md): keep these together.
    global_guide: bool = True  # attraction towards the next visibility-graph route point in sight
    guide_margin_m: float = 20.0  # routes keep this far outside every danger disk and polygon
    settle_right_of_way: bool = True  # a UAV settling on its goal does not yield to one further out
    overdue_after_s: float = 30.0  # no progress for this long: right of way (0 disables)
    overdue_release_m: float = 100.0  # ... until this much nearer than its best then
    # The third dimension (docs/tuning.md): keep these together.
    vertical_danger_band_m: float = 10.0  # a pair is in danger if |dz| is below this too
    vertical_warning_band_m: float = 10.0  # UAV pairs repel within band + this of height
    min_altitude_m: float = -1e4  # altitude hold floor (ENU up, metres); default: none
    max_altitude_m: float = 1e5  # altitude hold ceiling (the fence's ceiling lowers it)

    @property
    def max_turn_rad(self) -> float:
        """Phi in radians (per second)."""
        return math.radians(self.max_turn_deg)


@dataclass(frozen=True)
class TrafficConfig:
    """`[adsb]`: manned traffic as moving obstacles (defaults as ArduPilot's AP_Avoidance)."""

    enabled: bool = True
    protect_horizontal_m: float = 300.0  # AVD_F_DIST_XY
    protect_vertical_m: float = 100.0  # AVD_F_DIST_Z
    # The predicted track's length in time: ArduPilot's AVD_F_TIME is 30 s, too short for a
    # UAV at 10 m/s to leave a 300 m volume's path (docs/tuning.md, "Manned traffic").
    lookahead_s: float = 90.0
    timeout_s: float = 5.0  # a report older than this (tslc plus our own age) is dropped
    warning_band_m: float = 200.0  # the repulsion ring outside the protection volume
    action: TrafficAction = "descend"  # inside the predicted volume: descend, or hold
    # ADSB_VEHICLE asked of each autopilot on the daemon's link (SET_MESSAGE_INTERVAL #246):
    # ArduCopter sends none until asked (its MAVn_ADSB rate is 0) and sends one aircraft of its
    # list per message and each aircraft at most once a second (measured on ArduCopter SITL):
    # 25 Hz keeps every aircraft of its default list (ADSB_LIST_MAX 25) at 1 Hz, and it costs
    # no more than the aircraft there are.
    stream_rate_hz: float = 25.0


@dataclass(frozen=True)
class TrafficAircraftConfig:
    """`[[traffic]]`: one simulated aircraft flying at constant velocity (the stub, simulate)."""

    icao: int
    start: Point
    velocity_enu_mps: tuple[float, float, float]
    callsign: str = ""


@dataclass(frozen=True)
class AdsbSimConfig:
    """`[adsb_sim]`: random aircraft as ArduPilot's SIM_ADSB_COUNT, _RADIUS and _ALT."""

    count: int = 0
    radius_m: float = 10_000.0
    alt_m: float = 1000.0  # ENU up of the random aircraft
    speed_mps: float = 60.0
    seed: int = 0
    rate_hz: float = 2.0  # how often the simulated receiver refreshes its aircraft (1-5 Hz)


@dataclass(frozen=True)
class FaultConfig:
    """Seeded faults a stub vehicle injects (reliability tests); all off by default."""

    loss_in_pct: float = 0.0  # towards the vehicle
    loss_out_pct: float = 0.0  # from the vehicle
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    duplicate_pct: float = 0.0
    reorder_pct: float = 0.0
    gps_noise_m: float = 0.0  # sigma
    gps_glitch_per_min: float = 0.0
    gps_glitch_m: float = 50.0
    link_cut_at_s: float = -1.0  # negative: never
    link_cut_for_s: float = 0.0
    reboot_at_s: float = -1.0  # negative: never
    seed: int = 0


# --- Routes (issue 14): a vehicle's waypoints, from the config, the autopilot or a command.

WaypointAction = Literal["waypoint", "land", "rtl"]
MissionSource = Literal["", "autopilot"]
UnsupportedItems = Literal["skip", "refuse"]


@dataclass(frozen=True)
class RoutePoint:
    """One waypoint: where, how long to hold there, speed on the way, when it counts as reached.

    ``speed_mps`` NaN: the planner's own speeds; ``acceptance_m`` NaN: the planner's
    arrival tolerance. ``action`` "land" / "rtl": on reaching it, hand the vehicle over to
    the autopilot's LAND / RTL (a mission's NAV_LAND, NAV_RETURN_TO_LAUNCH). ``seq``: the
    mission item it came from (-1: not from a mission).
    """

    point: Point
    hold_s: float = 0.0
    speed_mps: float = math.nan
    acceptance_m: float = math.nan
    action: WaypointAction = "waypoint"
    seq: int = -1


@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle: system id, its MAVLink link (as the daemon sees it), goal and start."""

    system_id: int
    goal: Point
    link: str = ""
    component_id: int = 1
    name: str = ""
    start: Point | None = None
    depart_after_s: float = 0.0  # held at its start this long (launch times differ in a swarm)
    signing_key_file: str = ""
    signing_required: bool = False
    faults: FaultConfig = field(default_factory=FaultConfig)
    route: tuple[RoutePoint, ...] = ()  # empty: the goal is a one-point route
    mission: MissionSource = ""  # "autopilot": fly the mission downloaded from the vehicle

    @property
    def goal_given(self) -> bool:
        """False for mission "autopilot" without a goal (``Point()``: hold until it comes)."""
        return self.goal.enu is not None or self.goal.geo is not None

    def route_points(self) -> tuple[RoutePoint, ...]:
        """The configured route, or the goal as its only point."""
        return self.route or (RoutePoint(self.goal),)


@dataclass(frozen=True)
class ObstacleConfig:
    """A circular obstacle with its danger radius r_o."""

    center: Point
    danger_radius_m: float
    name: str = ""


@dataclass(frozen=True)
class PolygonConfig:
    """A polygon obstacle: its vertices (at least 3, a simple ring); inside it is danger."""

    vertices: tuple[Point, ...]
    name: str = ""


@dataclass(frozen=True)
class ZoneConfig:
    """A fence or an exclusion zone: a polygon, or a circle (``center`` and ``radius_m``)."""

    polygon: tuple[Point, ...] = ()
    center: Point | None = None
    radius_m: float = 0.0
    name: str = ""


@dataclass(frozen=True)
class GeometryConfig:
    """Polygon obstacles, the ``[fence]`` inclusion zone and its ``[[fence.exclusion]]`` zones."""

    polygons: tuple[PolygonConfig, ...] = ()
    fence: ZoneConfig | None = None
    exclusions: tuple[ZoneConfig, ...] = ()
    fence_source: MissionSource = ""  # "autopilot": the fence is downloaded from the vehicles

    @property
    def empty(self) -> bool:
        """True when there is no polygon, fence or exclusion zone."""
        return not self.polygons and self.fence is None and not self.exclusions


@dataclass(frozen=True)
class SimConfig:
    """`companion simulate`: how long and at what kinematic step."""

    duration_s: float = 180.0
    step_s: float = 0.02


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


PX4_STREAMS = ("onboard", "normal", "minimal")
ARDUPILOT_STREAMS = ("srn", "minimal")


@dataclass(frozen=True)
class StubConfig:
    """`sitl-stub`: autopilot personality and readiness timing."""

    autopilot: AutopilotKind = "ardupilot"
    home: GeoPoint | None = None  # used when the origin is "first fix"
    position_estimate_s: float = 2.0  # arming refused until then ("need position estimate")
    takeoff_ready_s: float = 4.0  # NAV_TAKEOFF refused (result 4) until then
    disarm_without_takeoff_s: float = 10.0
    telemetry_rate_hz: float = 10.0
    physics_rate_hz: float = 50.0
    guided_timeout_s: float = 3.0  # ArduCopter GUID_TIMEOUT
    offboard_loss_s: float = 1.0  # PX4 COM_OF_LOSS_T
    # Default streams: PX4 link mode ("onboard" ~400 msg/s as measured, "normal" the SITL GCS
    # link, "minimal" GLOBAL_POSITION_INT at telemetry_rate_hz and a few 1 Hz status
    # messages); ArduPilot "srn" (SRn_* defaults: HEARTBEAT only until asked) or "minimal".
    px4_stream: str = "onboard"
    ardupilot_stream: str = "srn"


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


@dataclass(frozen=True)
class StatusConfig:
    """`[status]`: the live map and Prometheus metrics over HTTP (off unless http_listen is set)."""

    http_listen: str = ""  # "HOST:PORT"; "": no HTTP listener
    token_file: str = ""  # 0600 file with the bearer token; required off loopback
    metrics: bool = False  # /metrics (Prometheus) on the same listener
    map_rate_hz: float = 4.0  # live-map snapshots per second while someone watches
    safety_window_s: float = 60.0  # minimum separation / clearance metrics cover this long

    @property
    def host_port(self) -> tuple[str, int]:
        """``http_listen`` split (validated by parse_config); IPv6 hosts without brackets."""
        host, _, port = self.http_listen.rpartition(":")
        return host.strip("[]"), int(port)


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


LINK_ID_STRIDE = 256  # vehicle id = stride * link index + system id (system ids are 8-bit)


def link_key(text: str) -> str:
    """A link string normalised (``udpin:0.0.0.0:14550`` form); the text itself if not valid."""
    if not text:
        return ""
    try:
        return str(parse_connection_string(text))
    except ValueError:
        return text


# ---------------------------------------------------------------------------
# Reading


class _Lines:
    """Best-effort map from a dotted key path to its line in the TOML text."""

    _header = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\- ]+?)\s*\]\]?\s*(#.*)?$")
    _key = re.compile(r"^\s*([A-Za-z0-9_\-]+)\s*=")

    def __init__(self, text: str) -> None:
        self.index: dict[str, int] = {}
        counts: dict[str, int] = {}
        section = ""
        for no, line in enumerate(text.splitlines(), start=1):
            m = self._header.match(line)
            if m:
                name = m.group(2).replace(" ", "")
                if m.group(1) == "[[":
                    # Array-of-tables: "vehicle" -> "vehicle[0]", nested "vehicle.faults" too.
                    n = counts.get(name, 0)
                    counts[name] = n + 1
                    section = f"{name}[{n}]"
                else:
                    parent, _, leaf = name.rpartition(".")
                    if parent and parent in counts:
                        section = f"{parent}[{counts[parent] - 1}].{leaf}"
                    else:
                        section = name
                self.index.setdefault(section, no)
                continue
            k = self._key.match(line)
            if k:
                self.index.setdefault(f"{section}.{k.group(1)}" if section else k.group(1), no)

    def line(self, key: str) -> int | None:
        """Return the line of ``key`` or of its nearest enclosing table."""
        while key:
            if key in self.index:
                return self.index[key]
            if key.endswith("]") and "[" in key:  # an item of an inline array: the array's key
                key = key[:key.rindex("[")]
                continue
            key = key.rpartition(".")[0] if "." in key else ""
        return None


class _Reader:
    """Typed access to one TOML table; records every error instead of raising at the first."""

    def __init__(self, ctx: _Context, table: dict[str, Any], path: str) -> None:
        self.ctx = ctx
        self.table = table
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, message: str) -> None:
        self.ctx.error(self.key(name), message)

    def _get(self, name: str, default: T, kind: str, ok: Callable[[Any], bool]) -> T:
        self.used.add(name)
        if name not in self.table:
            return default
        value = self.table[name]
        if not ok(value):
            self.error(name, f"expected {kind}, got {_describe(value)}")
            return default
        return value  # type: ignore[no-any-return]

    def number(
        self,
        name: str,
        default: float,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        hi_open: bool = False,
    ) -> float:
        if name in self.table and not _is_number(self.table[name]):
            self.used.add(name)
            self.error(name, f"expected a number, got {_describe(self.table[name])}")
            return default
        value = float(self._get(name, default, "a number", _is_number))
        if name in self.table and not math.isfinite(value):
            self.error(name, f"expected a finite number, got {value}")
            return default
        if lo is not None and (value <= lo if lo_open else value < lo):
            self.error(name, f"expected a value {'>' if lo_open else '>='} {lo:g}, got {value:g}")
            return default
        if hi is not None and (value >= hi if hi_open else value > hi):
            self.error(name, f"expected a value {'<' if hi_open else '<='} {hi:g}, got {value:g}")
            return default
        return value

    def integer(self, name: str, default: int, *, lo: int, hi: int) -> int:
        value = self._get(name, default, "an integer", _is_int)
        if not lo <= value <= hi:
            self.error(name, f"expected an integer in [{lo}, {hi}], got {value}")
            return default
        return value

    def required_integer(self, name: str, *, lo: int, hi: int) -> int | None:
        if name not in self.table:
            self.used.add(name)
            self.error(name, "is required")
            return None
        return self.integer(name, lo, lo=lo, hi=hi)

    def string(self, name: str, default: str) -> str:
        return self._get(name, default, "a string", lambda v: isinstance(v, str))

    def boolean(self, name: str, default: bool) -> bool:
        return self._get(name, default, "true or false", lambda v: isinstance(v, bool))

    def choice(self, name: str, default: str, options: tuple[str, ...]) -> Any:
        value = self.string(name, default)
        if value not in options:
            self.error(name, f"expected one of {', '.join(repr(o) for o in options)}, got {value!r}")
            return default
        return value

    def sub(self, name: str) -> _Reader | None:
        self.used.add(name)
        if name not in self.table:
            return None
        value = self.table[name]
        if not isinstance(value, dict):
            self.error(name, f"expected a table, got {_describe(value)}")
            return None
        return _Reader(self.ctx, value, self.key(name))

    def tables(self, name: str) -> Iterator[_Reader]:
        self.used.add(name)
        if name not in self.table:
            return
        value = self.table[name]
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.error(name, f"expected an array of tables ([[{name}]]), got {_describe(value)}")
            return
        for i, item in enumerate(value):
            yield _Reader(self.ctx, item, f"{self.key(name)}[{i}]")

    def done(self) -> None:
        for name in self.table:
            if name not in self.used:
                self.error(name, "unknown key")


class _Context:
    def __init__(self, file: str, text: str) -> None:
        self.file = file
        self.lines = _Lines(text)
        self.errors: list[ConfigError] = []

    def error(self, key: str, message: str) -> None:
        self.errors.append(ConfigError(self.file, key, message, self.lines.line(key)))


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _describe(v: object) -> str:
    if isinstance(v, bool):
        return f"boolean {str(v).lower()}"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, str):
        return f"string {v!r}"
    return f"{type(v).__name__} {v!r}"


def _geo(r: _Reader, alt_default: float | None) -> GeoPoint | None:
    lat = r.number("lat_deg", math.nan, lo=-90.0, hi=90.0)
    lon = r.number("lon_deg", math.nan, lo=-180.0, hi=180.0)
    alt = r.number("alt_m", math.nan if alt_default is None else alt_default, lo=-500.0, hi=1e5)
    for name, v in (("lat_deg", lat), ("lon_deg", lon), ("alt_m", alt)):
        if math.isnan(v) and name not in r.table:
            r.error(name, "is required")
    if any(math.isnan(v) for v in (lat, lon, alt)):
        return None
    return GeoPoint(lat, lon, alt)


def _point(r: _Reader | None, *, horizontal: bool) -> Point | None:
    """Read ``{east_m, north_m, up_m}`` or ``{lat_deg, lon_deg, alt_m}``."""
    if r is None:
        return None
    enu_keys = {"east_m", "north_m", "up_m"}
    geo_keys = {"lat_deg", "lon_deg", "alt_m"}
    keys = set(r.table)
    if keys & enu_keys and keys & geo_keys:
        r.ctx.error(r.path, "give either east_m/north_m/up_m or lat_deg/lon_deg/alt_m, not both")
        return None
    out: Point | None
    if keys & geo_keys:
        g = _geo(r, 0.0 if horizontal else None)
        out = Point(geo=g) if g else None
    else:
        e = r.number("east_m", math.nan, lo=-1e6, hi=1e6)
        n = r.number("north_m", math.nan, lo=-1e6, hi=1e6)
        u = r.number("up_m", 0.0, lo=-1e4, hi=1e5)
        for name, v in (("east_m", e), ("north_m", n)):
            if math.isnan(v) and name not in r.table:
                r.error(name, "is required")
        out = None if math.isnan(e) or math.isnan(n) else Point(enu=(e, n, u))
    r.done()
    return out


def _planner(r: _Reader | None) -> PlannerConfig:
    d = PlannerConfig()
    if r is None:
        return d
    p = PlannerConfig(
        danger_radius_m=r.number("danger_radius_m", d.danger_radius_m, lo=0.0, lo_open=True),
        warning_band_m=r.number("warning_band_m", d.warning_band_m, lo=0.0, lo_open=True),
        obstacle_warning_band_m=r.number(
            "obstacle_warning_band_m", d.obstacle_warning_band_m, lo=0.0, lo_open=True
        ),
        goal_radius_m=r.number("goal_radius_m", d.goal_radius_m, lo=0.0, lo_open=True),
        min_speed_mps=r.number("min_speed_mps", d.min_speed_mps, lo=0.0),
        max_speed_mps=r.number("max_speed_mps", d.max_speed_mps, lo=0.0, lo_open=True, hi=100.0),
        max_accel_mps2=r.number("max_accel_mps2", d.max_accel_mps2, lo=0.0, lo_open=True),
        max_turn_deg=r.number("max_turn_deg", d.max_turn_deg, lo=0.0, lo_open=True, hi=180.0),
        brake_angle_deg=r.number("brake_angle_deg", d.brake_angle_deg, lo=0.0, hi=180.0),
        attraction_gain_per_s=r.number(
            "attraction_gain_per_s", d.attraction_gain_per_s, lo=0.0, lo_open=True
        ),
        uav_repulsion_gain_m2ps=r.number(
            "uav_repulsion_gain_m2ps", d.uav_repulsion_gain_m2ps, lo=0.0
        ),
        obstacle_repulsion_gain_m4ps=r.number(
            "obstacle_repulsion_gain_m4ps", d.obstacle_repulsion_gain_m4ps, lo=0.0
        ),
        max_repulsion_mps=r.number("max_repulsion_mps", d.max_repulsion_mps, lo=0.0, lo_open=True),
        obstacle_form=r.choice("obstacle_form", d.obstacle_form, ("clearance", "paper")),
        uav_repulsion_form=r.choice(
            "uav_repulsion_form", d.uav_repulsion_form, ("corrected", "paper")
        ),
        yield_rule=r.choice("yield_rule", d.yield_rule, ("shorter-path", "symmetric")),
        yield_tie_m=r.number("yield_tie_m", d.yield_tie_m, lo=0.0),
        mutual_yield_distance_m=r.number(
            "mutual_yield_distance_m", d.mutual_yield_distance_m, lo=0.0
        ),
        mutual_yield_time_s=r.number("mutual_yield_time_s", d.mutual_yield_time_s, lo=0.0),
        goal_fade=r.boolean("goal_fade", d.goal_fade),
        obstacle_priority=r.boolean("obstacle_priority", d.obstacle_priority),
        floor_in_free_flight_only=r.boolean("floor_in_free_flight_only", d.floor_in_free_flight_only),
        predictive_repulsion=r.boolean("predictive_repulsion", d.predictive_repulsion),
        safety_filter=r.boolean("safety_filter", d.safety_filter),
        safety_non_yielders=r.boolean("safety_non_yielders", d.safety_non_yielders),
        safety_slide=r.boolean("safety_slide", d.safety_slide),
        safety_decel_mps2=r.number("safety_decel_mps2", d.safety_decel_mps2, lo=0.0, lo_open=True),
        safety_margin_m=r.number("safety_margin_m", d.safety_margin_m, lo=0.0),
        safety_lag_s=r.number("safety_lag_s", d.safety_lag_s, lo=0.0, hi=10.0),
        escape_enabled=r.boolean("escape_enabled", d.escape_enabled),
        escape_tolerance_deg=r.number("escape_tolerance_deg", d.escape_tolerance_deg, lo=0.0, hi=90.0),
        escape_min_resultant_mps=r.number(
            "escape_min_resultant_mps", d.escape_min_resultant_mps, lo=0.0
        ),
        stall_window_s=r.number("stall_window_s", d.stall_window_s, lo=0.0, lo_open=True),
        stall_min_progress_m=r.number(
            "stall_min_progress_m", d.stall_min_progress_m, lo=0.0
        ),
        arrival_tolerance_m=r.number("arrival_tolerance_m", d.arrival_tolerance_m, lo=0.0, lo_open=True),
        communication_range_m=r.number(
            "communication_range_m", d.communication_range_m, lo=0.0, lo_open=True
        ),
        turn_energy_weight_m_per_rad=r.number(
            "turn_energy_weight_m_per_rad", d.turn_energy_weight_m_per_rad, lo=0.0
        ),
        vertical_gain_per_s=r.number("vertical_gain_per_s", d.vertical_gain_per_s, lo=0.0, lo_open=True),
        max_climb_mps=r.number("max_climb_mps", d.max_climb_mps, lo=0.0, lo_open=True),
        tick_rate_hz=r.number("tick_rate_hz", d.tick_rate_hz, lo=1.0, hi=100.0),
    )
    p = _guide_keys(r, p)
    p = _vertical_keys(r, p)
    if p.min_speed_mps > p.max_speed_mps:
        r.error(
            "min_speed_mps",
            f"expected min_speed_mps <= max_speed_mps ({p.max_speed_mps:g}), got {p.min_speed_mps:g}",
        )
    r.done()
    return p


def _guide_keys(r: _Reader, p: PlannerConfig) -> PlannerConfig:
    """The global guide's and goal settling's planner keys."""
    return dataclasses.replace(
        p,
        global_guide=r.boolean("global_guide", p.global_guide),
        guide_margin_m=r.number("guide_margin_m", p.guide_margin_m, lo=0.0, hi=1000.0),
        settle_right_of_way=r.boolean("settle_right_of_way", p.settle_right_of_way),
        overdue_after_s=r.number("overdue_after_s", p.overdue_after_s, lo=0.0),
        overdue_release_m=r.number("overdue_release_m", p.overdue_release_m, lo=0.0),
    )


def _vertical_keys(r: _Reader, p: PlannerConfig) -> PlannerConfig:
    """The third dimension's planner keys: vertical bands and the altitude limits."""
    out = dataclasses.replace(
        p,
        vertical_danger_band_m=r.number("vertical_danger_band_m", p.vertical_danger_band_m,
                                        lo=0.0, lo_open=True),
        vertical_warning_band_m=r.number("vertical_warning_band_m", p.vertical_warning_band_m,
                                         lo=0.0),
        min_altitude_m=r.number("min_altitude_m", p.min_altitude_m, lo=-1e4, hi=1e5),
        max_altitude_m=r.number("max_altitude_m", p.max_altitude_m, lo=-1e4, hi=1e5),
    )
    if out.min_altitude_m > out.max_altitude_m:
        r.error("min_altitude_m", f"expected <= max_altitude_m ({out.max_altitude_m:g}), "
                f"got {out.min_altitude_m:g}")
    return out


def _adsb(r: _Reader | None) -> TrafficConfig:
    """`[adsb]`: how manned traffic is avoided."""
    d = TrafficConfig()
    if r is None:
        return d
    c = TrafficConfig(
        enabled=r.boolean("enabled", d.enabled),
        protect_horizontal_m=r.number("protect_horizontal_m", d.protect_horizontal_m,
                                      lo=0.0, lo_open=True, hi=1e5),
        protect_vertical_m=r.number("protect_vertical_m", d.protect_vertical_m,
                                    lo=0.0, lo_open=True, hi=1e5),
        lookahead_s=r.number("lookahead_s", d.lookahead_s, lo=0.0, hi=600.0),
        timeout_s=r.number("timeout_s", d.timeout_s, lo=0.0, lo_open=True, hi=600.0),
        warning_band_m=r.number("warning_band_m", d.warning_band_m, lo=0.0, lo_open=True,
                                hi=1e5),
        action=r.choice("action", d.action, ("descend", "hold")),
        stream_rate_hz=r.number("stream_rate_hz", d.stream_rate_hz, lo=0.0, lo_open=True, hi=100.0),
    )
    r.done()
    return c


def _traffic_aircraft(r: _Reader) -> TrafficAircraftConfig | None:
    """One `[[traffic]]` table."""
    icao = r.required_integer("icao", lo=1, hi=0xFFFFFF)
    callsign = r.string("callsign", "")
    if len(callsign) > 8:
        r.error("callsign", f"expected at most 8 characters, got {len(callsign)}")
    start = _point(r.sub("start"), horizontal=False)
    if "start" not in r.table:
        r.error("start", "is required")
    vel = (0.0, 0.0, 0.0)
    vr = r.sub("velocity")
    if vr is not None:
        vel = (vr.number("east_mps", 0.0, lo=-400.0, hi=400.0),
               vr.number("north_mps", 0.0, lo=-400.0, hi=400.0),
               vr.number("up_mps", 0.0, lo=-100.0, hi=100.0))
        vr.done()
    r.done()
    if icao is None or start is None:
        return None
    return TrafficAircraftConfig(icao, start, vel, callsign)


def _adsb_sim(r: _Reader | None) -> AdsbSimConfig:
    """`[adsb_sim]`: the stub's random aircraft."""
    d = AdsbSimConfig()
    if r is None:
        return d
    c = AdsbSimConfig(
        count=r.integer("count", d.count, lo=0, hi=1000),
        radius_m=r.number("radius_m", d.radius_m, lo=0.0, lo_open=True, hi=1e6),
        alt_m=r.number("alt_m", d.alt_m, lo=-1e4, hi=1e5),
        speed_mps=r.number("speed_mps", d.speed_mps, lo=0.0, hi=400.0),
        seed=r.integer("seed", d.seed, lo=0, hi=2**31 - 1),
        rate_hz=r.number("rate_hz", d.rate_hz, lo=1.0, hi=5.0),
    )
    r.done()
    return c


def _faults(r: _Reader | None) -> FaultConfig:
    d = FaultConfig()
    if r is None:
        return d
    f = FaultConfig(
        loss_in_pct=r.number("loss_in_pct", d.loss_in_pct, lo=0.0, hi=100.0),
        loss_out_pct=r.number("loss_out_pct", d.loss_out_pct, lo=0.0, hi=100.0),
        latency_ms=r.number("latency_ms", d.latency_ms, lo=0.0, hi=10000.0),
        jitter_ms=r.number("jitter_ms", d.jitter_ms, lo=0.0, hi=10000.0),
        duplicate_pct=r.number("duplicate_pct", d.duplicate_pct, lo=0.0, hi=100.0),
        reorder_pct=r.number("reorder_pct", d.reorder_pct, lo=0.0, hi=100.0),
        gps_noise_m=r.number("gps_noise_m", d.gps_noise_m, lo=0.0),
        gps_glitch_per_min=r.number("gps_glitch_per_min", d.gps_glitch_per_min, lo=0.0),
        gps_glitch_m=r.number("gps_glitch_m", d.gps_glitch_m, lo=0.0),
        link_cut_at_s=r.number("link_cut_at_s", d.link_cut_at_s),
        link_cut_for_s=r.number("link_cut_for_s", d.link_cut_for_s, lo=0.0),
        reboot_at_s=r.number("reboot_at_s", d.reboot_at_s),
        seed=r.integer("seed", d.seed, lo=0, hi=2**31 - 1),
    )
    r.done()
    return f


def _vehicle(r: _Reader) -> VehicleConfig | None:
    sysid = r.required_integer("system_id", lo=1, hi=255)
    goal = _point(r.sub("goal"), horizontal=False)
    route, mission = _route_keys(r)
    goal_given = "goal" in r.table
    if route and goal_given:
        r.error("route", "give either goal or route, not both (goal is a one-point route)")
    elif route:
        goal = route[-1].point
    elif not goal_given and mission != "autopilot":
        r.error("goal", "is required (or give route, or mission = \"autopilot\")")
    elif not goal_given:
        goal = Point()  # held where it is until its mission is downloaded
    v = VehicleConfig(
        system_id=sysid or 0,
        goal=goal if goal is not None else Point(enu=(0.0, 0.0, 0.0)),
        link=r.string("link", ""),
        component_id=r.integer("component_id", 1, lo=1, hi=255),
        name=r.string("name", ""),
        start=_point(r.sub("start"), horizontal=False),
        depart_after_s=r.number("depart_after_s", 0.0, lo=0.0, hi=86400.0),
        signing_key_file=r.string("signing_key_file", ""),
        signing_required=r.boolean("signing_required", False),
        faults=_faults(r.sub("faults")),
        route=route,
        mission=mission,
    )
    if v.link:
        try:
            parse_connection_string(v.link)
        except ValueError as exc:
            r.error("link", str(exc))
    r.done()
    return v if sysid is not None and goal is not None else None


def route_point(r: _Reader) -> RoutePoint | None:
    """One ``{east_m, north_m, up_m, hold_s, speed_mps, acceptance_m}`` (or lat/lon) table."""
    hold = r.number("hold_s", 0.0, lo=0.0, hi=86400.0)
    speed = r.number("speed_mps", math.nan, lo=0.0, lo_open=True, hi=100.0) \
        if "speed_mps" in r.table else math.nan
    accept = r.number("acceptance_m", math.nan, lo=0.0, lo_open=True, hi=10000.0) \
        if "acceptance_m" in r.table else math.nan
    pt = _point(r, horizontal=False)
    return RoutePoint(pt, hold, speed, accept) if pt is not None else None


def _route_keys(r: _Reader) -> tuple[tuple[RoutePoint, ...], MissionSource]:
    """A vehicle's ``route`` (array of point tables) and ``mission`` keys."""
    mission: MissionSource = r.choice("mission", "", ("", "autopilot"))
    pts = [p for p in (route_point(t) for t in r.tables("route")) if p is not None]
    if "route" in r.table and isinstance(r.table["route"], list) and not r.table["route"]:
        r.error("route", "expected at least one point")
    if pts and mission == "autopilot":
        r.error("route", 'give either route or mission = "autopilot", not both')
    return tuple(pts), mission


def _obstacle(r: _Reader) -> ObstacleConfig | None:
    if "polygon" in r.table:
        return None  # read by _polygon_obstacle
    center = _point(r.sub("center"), horizontal=True)
    if "center" not in r.table:
        r.error("center", "is required")
    if "danger_radius_m" not in r.table:
        r.error("danger_radius_m", "is required")
    radius = r.number("danger_radius_m", 1.0, lo=0.0, lo_open=True)
    o = ObstacleConfig(center=center or Point(enu=(0.0, 0.0, 0.0)), danger_radius_m=radius,
                       name=r.string("name", ""))
    r.done()
    return o if center is not None else None


def _origin(r: _Reader | None) -> GeoPoint | None:
    if r is None:
        return None
    mode = r.choice("mode", "fixed" if "lat_deg" in r.table else "first-fix", ("fixed", "first-fix"))
    if mode == "first-fix":
        for k in ("lat_deg", "lon_deg", "alt_m"):
            if k in r.table:
                r.used.add(k)
                r.error(k, 'not allowed with mode = "first-fix"')
        r.done()
        return None
    g = _geo(r, None)
    r.done()
    return g


def _sim(r: _Reader | None) -> SimConfig:
    d = SimConfig()
    if r is None:
        return d
    s = SimConfig(
        duration_s=r.number("duration_s", d.duration_s, lo=0.0, lo_open=True, hi=86400.0),
        step_s=r.number("step_s", d.step_s, lo=0.0, lo_open=True, hi=1.0),
    )
    r.done()
    return s


def _daemon(r: _Reader | None) -> DaemonConfig:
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


def _stub(r: _Reader | None) -> StubConfig:
    d = StubConfig()
    if r is None:
        return d
    home_r = r.sub("home")
    s = StubConfig(
        autopilot=r.choice("autopilot", d.autopilot, ("ardupilot", "px4")),
        home=_geo(home_r, 0.0) if home_r else None,
        position_estimate_s=r.number("position_estimate_s", d.position_estimate_s, lo=0.0),
        takeoff_ready_s=r.number("takeoff_ready_s", d.takeoff_ready_s, lo=0.0),
        disarm_without_takeoff_s=r.number(
            "disarm_without_takeoff_s", d.disarm_without_takeoff_s, lo=0.0, lo_open=True
        ),
        telemetry_rate_hz=r.number("telemetry_rate_hz", d.telemetry_rate_hz, lo=0.1, hi=200.0),
        physics_rate_hz=r.number("physics_rate_hz", d.physics_rate_hz, lo=1.0, hi=1000.0),
        guided_timeout_s=r.number("guided_timeout_s", d.guided_timeout_s, lo=0.0, lo_open=True),
        offboard_loss_s=r.number("offboard_loss_s", d.offboard_loss_s, lo=0.0, lo_open=True),
        px4_stream=r.choice("px4_stream", d.px4_stream, PX4_STREAMS),
        ardupilot_stream=r.choice("ardupilot_stream", d.ardupilot_stream, ARDUPILOT_STREAMS),
    )
    if home_r:
        home_r.done()
    r.done()
    return s


def _swarm(r: _Reader | None) -> SwarmConfig:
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


def _status(r: _Reader | None) -> StatusConfig:
    d = StatusConfig()
    if r is None:
        return d
    s = StatusConfig(
        http_listen=r.string("http_listen", d.http_listen),
        token_file=r.string("token_file", d.token_file),
        metrics=r.boolean("metrics", d.metrics),
        map_rate_hz=r.number("map_rate_hz", d.map_rate_hz, lo=0.1, hi=20.0),
        safety_window_s=r.number("safety_window_s", d.safety_window_s, lo=1.0, hi=86400.0),
    )
    if s.http_listen:
        host, sep, port = s.http_listen.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            r.error("http_listen", f'expected "HOST:PORT" (port 1-65535), got {s.http_listen!r}')
            s = StatusConfig()
    if s.http_listen and not s.token_file and not is_loopback(s.host_port[0]):
        r.error("token_file", f"is required when http_listen is not on loopback ({s.http_listen})")
    if s.metrics and not s.http_listen:
        r.error("metrics", "needs http_listen (metrics are served on that listener)")
    r.done()
    return s


def parse_config(text: str, file: str = "<config>") -> Config:
    """Validate TOML text into a Config; raise ConfigErrors listing every problem found."""
    ctx = _Context(file, text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ConfigErrors(
            [ConfigError(file, "", f"not valid TOML: {exc}", int(m.group(1)) if m else None)]
        ) from None
    root = _Reader(ctx, data, "")
    origin = _origin(root.sub("origin"))
    planner = _planner(root.sub("planner"))
    vehicle_readers = list(root.tables("vehicle"))
    vehicles = [v for v in (_vehicle(t) for t in vehicle_readers) if v is not None]
    obstacle_readers = list(root.tables("obstacle"))
    obstacles = [o for o in (_obstacle(t) for t in obstacle_readers) if o is not None]
    fence_text = data.get("fence")
    if isinstance(fence_text, str):  # fence = "autopilot": downloaded from the vehicles
        root.used.add("fence")
        src: MissionSource = "autopilot" if fence_text == "autopilot" else ""
        if not src:
            ctx.error("fence", f'expected a table or "autopilot", got {fence_text!r}')
        geometry = _geometry(None, obstacle_readers, src)
    else:
        geometry = _geometry(root.sub("fence"), obstacle_readers)
    sim = _sim(root.sub("sim"))
    daemon = _daemon(root.sub("daemon"))
    stub = _stub(root.sub("stub"))
    swarm = _swarm(root.sub("swarm"))
    status = _status(root.sub("status"))
    adsb = _adsb(root.sub("adsb"))
    traffic = [a for a in (_traffic_aircraft(t) for t in root.tables("traffic")) if a is not None]
    adsb_sim = _adsb_sim(root.sub("adsb_sim"))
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
    ) or any(o.center.geo is not None for o in obstacles) or _geometry_uses_geo(geometry) \
        or any(a.start.geo is not None for a in traffic)
    if geo_used and origin is None:
        ctx.error("origin", "positions given as lat/lon need an explicit origin")
    if not ctx.errors:
        _check_geometry(ctx, origin, vehicles, obstacles, geometry, obstacle_readers)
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


# ---------------------------------------------------------------------------
# Polygons and the fence: read, then checked once against the vehicles' starts and goals.


def _vertices(r: _Reader, name: str) -> tuple[Point, ...]:
    """An array of ``{east_m, north_m}`` or ``{lat_deg, lon_deg}`` vertices."""
    out = []
    for vr in r.tables(name):
        pt = _point(vr, horizontal=True)
        if pt is not None:
            out.append(pt)
    return tuple(out)


def _polygon_obstacle(r: _Reader) -> PolygonConfig | None:
    if "polygon" not in r.table:
        return None
    for k in ("center", "danger_radius_m"):
        if k in r.table:
            r.used.add(k)
            r.error(k, "not allowed with polygon (the polygon is the danger area)")
    verts = _vertices(r, "polygon")
    name = r.string("name", "")
    r.done()
    return PolygonConfig(verts, name)


def _zone(r: _Reader) -> ZoneConfig | None:
    """A fence or exclusion zone: ``polygon = [...]`` or ``center`` and ``radius_m``."""
    name = r.string("name", "")
    if "polygon" in r.table:
        for k in ("center", "radius_m"):
            if k in r.table:
                r.used.add(k)
                r.error(k, "give either polygon or center and radius_m, not both")
        z = ZoneConfig(polygon=_vertices(r, "polygon"), name=name)
        r.done()
        return z
    center = _point(r.sub("center"), horizontal=True)
    if "center" not in r.table:
        r.error("center", "is required (or give polygon)")
    if "radius_m" not in r.table:
        r.error("radius_m", "is required (or give polygon)")
    radius = r.number("radius_m", 1.0, lo=0.0, lo_open=True)
    r.done()
    return ZoneConfig(center=center, radius_m=radius, name=name) if center is not None else None


def _geometry(fence_r: _Reader | None, obstacle_readers: list[_Reader],
              fence_source: MissionSource = "") -> GeometryConfig:
    polygons = tuple(p for p in (_polygon_obstacle(t) for t in obstacle_readers) if p is not None)
    fence = None
    exclusions: list[ZoneConfig] = []
    if fence_r is not None and "source" in fence_r.table:
        fence_source = fence_r.choice("source", "", ("", "autopilot"))
        if fence_source:
            fence_r.done()  # the autopilot's fence replaces every zone: nothing else is read
            return GeometryConfig(polygons, None, (), fence_source)
    if fence_r is not None:
        exclusion_readers = list(fence_r.tables("exclusion"))
        has_zone = "polygon" in fence_r.table or "center" in fence_r.table
        if not has_zone and "radius_m" not in fence_r.table:
            fence_r.used.add("name")  # [fence] with exclusion zones only: no inclusion zone
            fence_r.done()
        else:
            fence_r.table = {k: v for k, v in fence_r.table.items() if k != "exclusion"}
            fence = _zone(fence_r)
        exclusions = [z for z in (_zone(t) for t in exclusion_readers) if z is not None]
    return GeometryConfig(polygons, fence, tuple(exclusions), fence_source)


def _geometry_uses_geo(g: GeometryConfig) -> bool:
    zones = [*([g.fence] if g.fence else []), *g.exclusions]
    pts = [v for p in g.polygons for v in p.vertices] + [v for z in zones for v in z.polygon]
    pts += [z.center for z in zones if z.center is not None]
    return any(p.geo is not None for p in pts)


def _check_geometry(
    ctx: _Context,
    origin: GeoPoint | None,
    vehicles: list[VehicleConfig],
    obstacles: list[ObstacleConfig],
    g: GeometryConfig,
    obstacle_readers: list[_Reader],
) -> None:
    """Polygons simple with >= 3 vertices; no start or goal in danger or outside the fence."""
    import numpy as np

    from companion.geodesy import EnuFrame
    from companion.geometry.shapes import polygon_problem

    frame = EnuFrame(origin) if origin is not None else None

    def xy(p: Point) -> tuple[float, float]:
        if p.enu is not None:
            return p.enu[0], p.enu[1]
        assert p.geo is not None and frame is not None
        e = frame.point(p.geo)
        return float(e[0]), float(e[1])

    def ring(pts: tuple[Point, ...]) -> Any:
        return np.array([xy(p) for p in pts], dtype=np.float64).reshape(-1, 2)

    poly_keys = [f"obstacle[{i}].polygon" for i, t in enumerate(obstacle_readers)
                 if "polygon" in t.table]
    bad = False
    shapes: list[tuple[str, Any]] = []  # (key, (K, 2) vertices) of the forbidden polygons
    for key, pc in zip(poly_keys, g.polygons, strict=True):
        why = polygon_problem(ring(pc.vertices))
        if why:
            ctx.error(key, why)
            bad = True
        shapes.append((key, ring(pc.vertices)))
    zones = [("fence", g.fence)] if g.fence else []
    zones += [(f"fence.exclusion[{j}]", z) for j, z in enumerate(g.exclusions)]
    for key, z in zones:
        if z.polygon:
            why = polygon_problem(ring(z.polygon))
            if why:
                ctx.error(f"{key}.polygon", why)
                bad = True
            if key != "fence":
                shapes.append((f"{key}.polygon", ring(z.polygon)))
    if bad:
        return
    import shapely

    from companion.geometry.shapes import Fence, fence_polygon, make_polygon

    forbidden = [(k, make_polygon(v)) for k, v in shapes]
    forbidden += [(f"obstacle[{i}]", shapely.Point(xy(o.center)).buffer(o.danger_radius_m))
                  for i, o in enumerate(obstacles)]
    forbidden += [(f"fence.exclusion[{j}]", shapely.Point(xy(z.center)).buffer(z.radius_m))
                  for j, z in enumerate(g.exclusions) if z.center is not None]
    fence = None
    if g.fence is not None and g.fence.polygon:
        fence = make_polygon(ring(g.fence.polygon))
    elif g.fence is not None and g.fence.center is not None:
        # The same polygon the planner and the judge use for a circular fence.
        fence = fence_polygon(Fence(center=np.array(xy(g.fence.center)), radius_m=g.fence.radius_m))
    for i, v in enumerate(vehicles):
        points: list[tuple[str, Point | None]] = [("start", v.start)]
        if v.route:
            points += [(f"route[{k}]", rp.point) for k, rp in enumerate(v.route)]
        elif v.goal_given:
            points.append(("goal", v.goal))
        for what, pt in points:
            if pt is None:
                continue
            why = point_problem(xy(pt), forbidden, fence)
            if why:
                ctx.error(f"vehicle[{i}].{what}", why)


def point_problem(p: tuple[float, float], forbidden: list[tuple[str, Any]], fence: Any) -> str:
    """Why a point cannot be a target ('' if it can): inside a danger area, outside the fence."""
    import shapely

    here = shapely.Point(p)
    for key, shape in forbidden:
        if shape.intersects(here):
            return f"inside {key}"
    if fence is not None and not fence.contains(here):
        return "outside the fence"
    return ""


def parse_route_points(points: Any, file: str = "<route>",
                       text: str = "") -> tuple[RoutePoint, ...]:
    """A route given as a list of point tables (a route file's ``route``, a command's points).

    Raises ConfigErrors (one line per problem, with the line in ``text`` when given).
    """
    ctx = _Context(file, text)
    r = _Reader(ctx, {"route": points}, "")
    pts = [p for p in (route_point(t) for t in r.tables("route")) if p is not None]
    if (not isinstance(points, list) or not points) and not ctx.errors:
        ctx.error("route", "expected at least one point")
    if ctx.errors:
        raise ConfigErrors(ctx.errors)
    return tuple(pts)


def load_route_file(path: str | Path) -> list[Any]:
    """A route file (TOML: ``route = [{...}]`` or ``[[route]]`` tables): its points, checked."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except OSError as exc:
        raise ConfigErrors([ConfigError(str(p), "", f"cannot read: {exc.strerror}")]) from None
    except UnicodeDecodeError:
        raise ConfigErrors([ConfigError(str(p), "", "not UTF-8 text")]) from None
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ConfigErrors([ConfigError(str(p), "", f"not valid TOML: {exc}",
                                        int(m.group(1)) if m else None)]) from None
    unknown = sorted(set(data) - {"route"})
    if unknown:
        raise ConfigErrors([ConfigError(str(p), unknown[0], "unknown key (a route file has "
                                        "only route)", _Lines(text).line(unknown[0]))])
    points = data.get("route")
    parse_route_points(points, str(p), text)
    assert isinstance(points, list)
    return points


def _read_text(p: Path) -> str:
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigErrors([ConfigError(str(p), "", f"cannot read: {exc.strerror}")]) from None
    except UnicodeDecodeError:
        raise ConfigErrors([ConfigError(str(p), "", "not UTF-8 text")]) from None


def load_config(path: str | Path) -> Config:
    """Read and validate a config file; raise ConfigErrors (one line per problem)."""
    p = Path(path)
    return parse_config(_read_text(p), str(p))


def load_swarm_section(path: str | Path) -> SwarmConfig:
    """Only the ``[swarm]`` section of a file (a daemon's config, or a ground station's file
    with nothing else): what a client needs to reach the broker. ConfigErrors if it is missing
    or wrong; the rest of the file is not looked at."""
    p = Path(path)
    text = _read_text(p)
    ctx = _Context(str(p), text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigErrors([ConfigError(str(p), "", f"not valid TOML: {exc}")]) from None
    r = _Reader(ctx, data, "").sub("swarm")
    if r is None:
        ctx.error("swarm", "a [swarm] section (broker_host, credentials_file, ...) is required")
    s = _swarm(r)
    if ctx.errors:
        raise ConfigErrors(ctx.errors)
    return s
