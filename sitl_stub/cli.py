"""The `sitl-stub` command: spawn simulated vehicles from a config file or a count and a port."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from companion.config import (
    ARDUPILOT_STREAMS,
    PX4_STREAMS,
    Config,
    FaultConfig,
    GeoPoint,
    StubConfig,
    load_config,
)
from companion.errors import ConfigError, ConfigErrors
from companion.geodesy import EnuFrame
from companion.geometry.shapes import Shapes
from companion.links import Endpoint, parse_connection_string
from companion.scenario import obstacles_of, shapes_of
from sitl_stub.server import FloatArray, StubServer, VehicleSpec
from sitl_stub.traffic import TrafficSim
from sitl_stub.vehicle import load_signing_key

EX_OK = 0
EX_CONFIG = 78  # sysexits.h EX_CONFIG, as `companion` uses
CLI = "<command line>"
ARDUPILOT_SITL_HOME = GeoPoint(-35.363261, 149.165230, 584.0)
GRID_SPACING_M = 5.0

# Command-line overrides of StubConfig and FaultConfig: (option, field, lower bound).
STUB_OPTIONS: tuple[tuple[str, str, float], ...] = (
    ("--position-estimate-s", "position_estimate_s", 0.0),
    ("--takeoff-ready-s", "takeoff_ready_s", 0.0),
    ("--disarm-without-takeoff-s", "disarm_without_takeoff_s", 0.0),
    ("--telemetry-rate-hz", "telemetry_rate_hz", 0.1),
    ("--physics-rate-hz", "physics_rate_hz", 1.0),
    ("--guided-timeout-s", "guided_timeout_s", 0.0),
    ("--offboard-loss-s", "offboard_loss_s", 0.0),
)
FAULT_OPTIONS: tuple[tuple[str, str, float], ...] = (
    ("--loss-in-pct", "loss_in_pct", 0.0),
    ("--loss-out-pct", "loss_out_pct", 0.0),
    ("--latency-ms", "latency_ms", 0.0),
    ("--jitter-ms", "jitter_ms", 0.0),
    ("--duplicate-pct", "duplicate_pct", 0.0),
    ("--reorder-pct", "reorder_pct", 0.0),
    ("--gps-noise-m", "gps_noise_m", 0.0),
    ("--gps-glitch-per-min", "gps_glitch_per_min", 0.0),
    ("--gps-glitch-m", "gps_glitch_m", 0.0),
    ("--link-cut-at-s", "link_cut_at_s", -math.inf),
    ("--link-cut-for-s", "link_cut_for_s", 0.0),
    ("--reboot-at-s", "reboot_at_s", -math.inf),
)
PCT_FIELDS = frozenset({"loss_in_pct", "loss_out_pct", "duplicate_pct", "reorder_pct"})


def build_parser() -> argparse.ArgumentParser:
    """The argument parser."""
    p = argparse.ArgumentParser(
        prog="sitl-stub",
        description="MAVLink kinematic vehicle simulator (ArduCopter or PX4 personality).",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", metavar="FILE", help="spawn the vehicles of a config file")
    src.add_argument("--vehicles", type=int, metavar="N", help="spawn N vehicles, ids 1..N")
    p.add_argument("--base-port", type=int, default=14551, metavar="P",
                   help="with --vehicles: vehicle k listens on UDP 127.0.0.1:P+k-1")
    p.add_argument("--home", metavar="LAT,LON,ALT", help="home / ENU origin when none is set")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), help="personality")
    p.add_argument("--px4-stream", choices=PX4_STREAMS,
                   help="PX4 default streams: onboard (~400 msg/s), normal, minimal")
    p.add_argument("--ardupilot-stream", choices=ARDUPILOT_STREAMS,
                   help="ArduPilot default streams: srn (SRn_* defaults), minimal")
    p.add_argument("--truth-log", metavar="FILE.jsonl", default="", help="true state, every step")
    p.add_argument("--seed", type=int, help="fault seed for every vehicle")
    p.add_argument("--out", action="append", default=[], metavar="udp:HOST:PORT",
                   help="also push every vehicle's telemetry to this address (repeatable)")
    p.add_argument("--signing-key-file", metavar="FILE",
                   help="MAVLink 2 signing key (32 raw bytes or 64 hex chars) for every vehicle")
    for opt, name, _ in STUB_OPTIONS + FAULT_OPTIONS:
        p.add_argument(opt, type=float, dest=name, metavar="X", default=None)
    return p


def _parse_home(text: str | None) -> GeoPoint | None:
    if text is None:
        return None
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise ConfigErrors([ConfigError(CLI, "--home", f"expected LAT,LON,ALT, got {text!r}")]) \
            from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise ConfigErrors([ConfigError(CLI, "--home", f"out of range: {text!r}")])
    return GeoPoint(lat, lon, alt)


def _overrides(
    args: argparse.Namespace, options: tuple[tuple[str, str, float], ...], errors: list[ConfigError]
) -> dict[str, float]:
    out: dict[str, float] = {}
    for opt, name, lo in options:
        value = getattr(args, name)
        if value is None:
            continue
        if not math.isfinite(value) or value < lo or (name in PCT_FIELDS and value > 100.0):
            errors.append(ConfigError(CLI, opt, f"invalid value {value:g}"))
            continue
        out[name] = value
    return out


def _read_key(path: str, where: str, key: str) -> bytes:
    try:
        return load_signing_key(Path(path).read_bytes())
    except OSError as exc:
        raise ConfigErrors([ConfigError(where, key, f"cannot read {path}: {exc.strerror}")]) \
            from None
    except ValueError as exc:
        raise ConfigErrors([ConfigError(where, key, f"{path}: {exc}")]) from None


def _out_links(args: argparse.Namespace, errors: list[ConfigError]) -> tuple[Endpoint, ...]:
    links = []
    for text in args.out:
        # --out udp:HOST:PORT pushes to a listener, i.e. the daemon-side "udpin" link.
        t = text.removeprefix("udp:").removeprefix("udpin:")
        try:
            links.append(parse_connection_string(f"udpin:{t}"))
        except ValueError as exc:
            errors.append(ConfigError(CLI, "--out", str(exc)))
    return tuple(links)


def resolve(args: argparse.Namespace) -> tuple[EnuFrame, list[VehicleSpec], StubConfig]:
    """Turn the command line (and config file) into an ENU frame and vehicle specs."""
    errors: list[ConfigError] = []
    home = _parse_home(args.home)
    cfg: Config | None = load_config(args.config) if args.config else None
    stub = cfg.stub if cfg is not None else StubConfig()
    stub_over: dict[str, object] = dict(_overrides(args, STUB_OPTIONS, errors))
    for name in ("autopilot", "px4_stream", "ardupilot_stream"):
        if getattr(args, name):
            stub_over[name] = getattr(args, name)
    fault_over: dict[str, object] = dict(_overrides(args, FAULT_OPTIONS, errors))
    if args.seed is not None:
        fault_over["seed"] = args.seed
    outs = _out_links(args, errors)
    common_key = (
        _read_key(args.signing_key_file, CLI, "--signing-key-file")
        if args.signing_key_file else None
    )
    stub = dataclasses.replace(stub, **stub_over)  # type: ignore[arg-type]
    specs: list[VehicleSpec] = []
    if cfg is None:
        origin = home or ARDUPILOT_SITL_HOME
        n = args.vehicles
        if not 1 <= n <= 255:
            errors.append(ConfigError(CLI, "--vehicles", f"expected 1..255, got {n}"))
        if not (args.base_port >= 1 and args.base_port + max(n, 1) - 1 <= 65535):
            errors.append(ConfigError(CLI, "--base-port", f"ports out of range: {args.base_port}"))
        if errors:
            raise ConfigErrors(errors)
        cols = max(1, math.ceil(math.sqrt(n)))
        faults = dataclasses.replace(FaultConfig(), **fault_over)  # type: ignore[arg-type]
        for k in range(n):
            ep = Endpoint(kind="udpout", host="127.0.0.1", port=args.base_port + k)
            start = ((k % cols) * GRID_SPACING_M, (k // cols) * GRID_SPACING_M, 0.0)
            specs.append(VehicleSpec(k + 1, start, (ep, *outs), faults, common_key))
        return EnuFrame(origin), specs, stub
    origin = cfg.origin or cfg.stub.home or home or ARDUPILOT_SITL_HOME
    frame = EnuFrame(origin)
    cols = max(1, math.ceil(math.sqrt(len(cfg.vehicles))))
    base = Path(cfg.path).parent
    ids = cfg.vehicle_ids()
    for idx, v in enumerate(cfg.vehicles):
        key = f"vehicle[{idx}]"
        links: list[Endpoint] = []
        if not v.link:
            errors.append(ConfigError(cfg.path, f"{key}.link", "sitl-stub needs a link to serve"))
        else:
            ep = parse_connection_string(v.link)  # validated by load_config
            if ep.kind not in ("udpin", "udpout", "tcp"):
                errors.append(ConfigError(cfg.path, f"{key}.link",
                                          f"sitl-stub serves udpin, udpout and tcp, not {ep.kind}"))
            links.append(ep)
        if v.start is None:
            start = ((idx % cols) * GRID_SPACING_M, (idx // cols) * GRID_SPACING_M, 0.0)
        elif v.start.enu is not None:
            start = v.start.enu
        else:
            assert v.start.geo is not None
            e, nn, u = (float(x) for x in frame.point(v.start.geo))
            start = (e, nn, u)
        faults = dataclasses.replace(v.faults, **fault_over)  # type: ignore[arg-type]
        vkey = common_key
        if v.signing_key_file:
            path = Path(v.signing_key_file)
            vkey = _read_key(str(path if path.is_absolute() else base / path), cfg.path,
                             f"{key}.signing_key_file")
        specs.append(VehicleSpec(v.system_id, start, (*links, *outs), faults, vkey, ids[idx]))
    if errors:
        raise ConfigErrors(errors)
    return frame, specs, stub


def _hazards(config: str | None, frame: EnuFrame) -> tuple[FloatArray, FloatArray, Shapes] | None:
    """The config's obstacles, polygons and fence in the stub's frame (None without a config)."""
    if not config:
        return None
    cfg = load_config(config)
    obs = obstacles_of(cfg, frame)
    return obs.centers, obs.radii, shapes_of(cfg, frame)


def _traffic(config: str | None, frame: EnuFrame) -> TrafficSim | None:
    """The config's `[[traffic]]` and `[adsb_sim]` aircraft (None without any)."""
    if not config:
        return None
    cfg = load_config(config)
    if not cfg.traffic and not cfg.adsb_sim.count:
        return None
    return TrafficSim(frame, cfg.traffic, cfg.adsb_sim)


async def _serve(frame: EnuFrame, specs: list[VehicleSpec], stub: StubConfig, truth: str,
                 hazards: tuple[FloatArray, FloatArray, Shapes] | None = None,
                 traffic: TrafficSim | None = None) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    async with StubServer(frame, specs, stub, truth_log=truth, hazards=hazards,
                          traffic=traffic) as server:
        await server.run(stop)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        frame, specs, stub = resolve(args)
        hazards = _hazards(args.config, frame)
        traffic = _traffic(args.config, frame)
    except ConfigErrors as exc:
        for e in exc.errors:
            print(e.one_line(), file=sys.stderr)
        return EX_CONFIG
    try:
        asyncio.run(_serve(frame, specs, stub, args.truth_log, hazards, traffic))
    except OSError as exc:
        # A port already taken is a user-level problem: one line, no traceback.
        print(f"sitl-stub: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    return EX_OK


if __name__ == "__main__":
    sys.exit(main())
