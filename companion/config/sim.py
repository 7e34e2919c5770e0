"""The stub and the simulation: [sim], [stub], [faults] and [vehicle.faults], [[traffic]] aircraft
and [adsb_sim]."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from companion.config.points import Point, read_geo, read_point
from companion.config.reader import Reader
from companion.geodesy import GeoPoint

AutopilotKind = Literal["ardupilot", "px4"]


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


@dataclass(frozen=True)
class SimConfig:
    """`companion simulate`: how long and at what kinematic step."""

    duration_s: float = 180.0
    step_s: float = 0.02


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


def read_traffic_aircraft(r: Reader) -> TrafficAircraftConfig | None:
    """One `[[traffic]]` table."""
    icao = r.required_integer("icao", lo=1, hi=0xFFFFFF)
    callsign = r.string("callsign", "")
    if len(callsign) > 8:
        r.error("callsign", f"expected at most 8 characters, got {len(callsign)}")
    start = read_point(r.sub("start"), horizontal=False)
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


def read_adsb_sim(r: Reader | None) -> AdsbSimConfig:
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


def read_faults(r: Reader | None) -> FaultConfig:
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


def read_sim(r: Reader | None) -> SimConfig:
    d = SimConfig()
    if r is None:
        return d
    s = SimConfig(
        duration_s=r.number("duration_s", d.duration_s, lo=0.0, lo_open=True, hi=86400.0),
        step_s=r.number("step_s", d.step_s, lo=0.0, lo_open=True, hi=1.0),
    )
    r.done()
    return s


def read_stub(r: Reader | None) -> StubConfig:
    d = StubConfig()
    if r is None:
        return d
    home_r = r.sub("home")
    s = StubConfig(
        autopilot=r.choice("autopilot", d.autopilot, ("ardupilot", "px4")),
        home=read_geo(home_r, 0.0) if home_r else None,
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
