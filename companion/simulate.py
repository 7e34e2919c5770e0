"""`companion simulate FILE`: fly a scenario in-process with the stub's kinematic model."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import Config, PlannerConfig, TrafficConfig, load_config
from companion.errors import CompanionError
from companion.flightlog import SCHEMA_VERSION, FlightLog
from companion.geodesy import EnuFrame
from companion.mission.route import ResolvedRoute, RouteTable, resolve_route
from companion.planner import FleetInput, Planner
from companion.report import Tracks, compute_report, format_table
from companion.scenario import Scenario, scenario_of, shapes_meta
from companion.traffic import TrafficTracker, report_of
from sitl_stub.kinematics import PointMassFleet, VehicleModel

FloatArray = NDArray[np.float64]

VARIANTS = ("default", "classic", "no-guide", "symmetric", "no-escape", "paper")
SETTLE_AFTER_ARRIVAL_S = 1.0  # keep simulating this long once every vehicle has arrived
RECORD_EVERY_S = 0.1  # trajectory sample spacing kept for the report and the plot
TRAFFIC_REPORT_S = 0.5  # `[[traffic]]` aircraft are heard at 2 Hz, as the stub sends them


def apply_variant(cfg: PlannerConfig, variant: str) -> PlannerConfig:
    """Return the planner config of a named baseline (spec: Departures, and the printed form)."""
    if variant == "default":
        return cfg
    if variant == "classic":
        # The planner before the give-way: every yielder pushed by the repulsion of [5]-[6],
        # the classic push near the goals, the slide at full size, both yielding within 30 m
        # and the filter stopping 3 m outside r_u (its tight distance and margin then).
        return dataclasses.replace(cfg, velocity_yield=False, traffic_wait=False,
                                   traffic_timed=False, goal_give_way=False,
                                   safety_slide_scaled=False, mutual_yield_distance_m=30.0,
                                   safety_margin_m=3.0, aside_distance_m=30.0)
    if variant == "no-guide":
        return dataclasses.replace(cfg, global_guide=False)
    if variant == "symmetric":
        return dataclasses.replace(cfg, yield_rule="symmetric")
    if variant == "no-escape":
        return dataclasses.replace(cfg, escape_enabled=False)
    if variant == "paper":
        return dataclasses.replace(
            cfg,
            obstacle_form="paper",
            uav_repulsion_form="paper",
            mutual_yield_distance_m=0.0,
            mutual_yield_time_s=0.0,
            brake_angle_deg=180.0,
            goal_fade=False,
            settling_band_m=0.0,  # off by default too; kept off here whatever the default
            obstacle_priority=False,
            floor_in_free_flight_only=False,
            safety_filter=False,
            predictive_repulsion=False,
            velocity_yield=False,
            goal_give_way=False,
            safety_slide_scaled=False,
            traffic_wait=False,
            traffic_timed=False,
        )
    raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")


@dataclass(frozen=True)
class SimResult:
    """A finished simulation: the sampled tracks, the report, and per-sample decisions."""

    tracks: Tracks
    report: dict[str, Any]
    yielded: NDArray[np.bool_]  # (N,) ever yielded
    escaped: NDArray[np.bool_]  # (N,) ever escaped
    routes: dict[int, FloatArray] = dataclasses.field(default_factory=dict)  # first guide route


def cap_speed(v: FloatArray, cap: FloatArray) -> FloatArray:
    """Horizontal speed limited to ``cap`` per row (NaN: no limit), as the daemon does."""
    h = np.hypot(v[:, 0], v[:, 1])
    scale = np.where(np.isfinite(cap) & (h > cap), cap / np.maximum(h, 1e-9), 1.0)
    out = v.copy()
    out[:, :2] *= scale[:, None]
    return out


def config_legs(cfg: Config) -> dict[int, list[FloatArray]]:
    """Each configured route of more than one point in ENU (the plot marks the legs)."""
    frame = EnuFrame(scenario_of(cfg).origin)
    return {vid: [resolve_route(v.route, frame, 0.0, "config").points]
            for v, vid in zip(cfg.vehicles, cfg.vehicle_ids(), strict=True) if len(v.route) > 1}


def run_simulation(
    cfg: Config,
    *,
    variant: str = "default",
    planner_cfg: PlannerConfig | None = None,
    log: FlightLog | None = None,
    model: VehicleModel | None = None,
) -> SimResult:
    """Fly ``cfg``'s vehicles from their starts to their goals; no sockets, no wall clock."""
    pc = apply_variant(planner_cfg or cfg.planner, variant)
    sc = scenario_of(cfg)
    if np.isnan(sc.starts).any():
        missing = [int(i) for i, s in zip(sc.ids, sc.starts, strict=True) if np.isnan(s).any()]
        raise CompanionError(f"{cfg.path}: simulate needs a start for every vehicle; missing: {missing}")
    if any(not v.goal_given for v in cfg.vehicles):
        raise CompanionError(f"{cfg.path}: simulate needs a goal or route for every vehicle "
                             '(mission = "autopilot" is flown by companion run)')
    frame = EnuFrame(sc.origin)
    legs = [resolve_route(v.route_points(), frame, pc.arrival_tolerance_m, "config")
            for v in cfg.vehicles] if any(v.route for v in cfg.vehicles) else None
    return simulate_scenario(sc, pc, cfg.sim.duration_s, cfg.sim.step_s, log=log, model=model,
                             legs=legs, adsb=cfg.adsb)


def simulate_scenario(
    sc: Scenario,
    pc: PlannerConfig,
    duration_s: float,
    step_s: float,
    *,
    log: FlightLog | None = None,
    model: VehicleModel | None = None,
    legs: list[ResolvedRoute] | None = None,
    adsb: TrafficConfig | None = None,
) -> SimResult:
    """The simulation loop: planner at its tick rate, kinematics at ``step_s``.

    ``legs`` (one route per vehicle): flown leg by leg as `companion run` flies them (the leg's
    point is the goal row, holds, speed caps, arrival only at the end). The scenario's aircraft
    fly at constant velocity; the planner hears them as ADS-B reports every TRAFFIC_REPORT_S
    (through a TrafficTracker, as the daemon does).
    """
    n = sc.ids.shape[0]
    goals = sc.goals.copy()
    table = RouteTable(goals)
    slots = np.arange(n, dtype=np.int64)
    for s, r in enumerate(legs or []):
        table.assign(s, r, 0.0)
    tcfg = adsb or TrafficConfig()
    planner = Planner(pc, sc.obstacles, sc.shapes, tcfg)
    tracker = TrafficTracker(tcfg)
    n_air = sc.traffic_icao.shape[0]
    air: list[FloatArray] = [sc.traffic_starts.copy()]
    next_report = 0.0
    fleet = PointMassFleet(sc.starts.copy(), model)
    tick = 1.0 / pc.tick_rate_hz
    steps_per_tick = max(1, round(tick / step_s))
    dt = tick / steps_per_tick
    record_every = max(1, round(RECORD_EVERY_S / dt))
    travelled = np.zeros(n)
    v_cmd = np.zeros((n, 3))
    times: list[float] = [0.0]
    samples: list[FloatArray] = [fleet.pos.copy()]
    yielded = np.zeros(n, dtype=bool)
    escaped = np.zeros(n, dtype=bool)
    routes: dict[int, FloatArray] = {}  # each vehicle's first route (the plot draws it)
    prev_y = np.zeros(n, dtype=bool)
    prev_e = np.zeros(n, dtype=bool)
    prev_a = np.zeros(n, dtype=bool)
    if log is not None:
        log.write(_meta(sc, pc), 0.0)
        for vid, r in zip(sc.ids.tolist(), legs or [], strict=False):
            log.write({"type": "legs", "id": vid, "sysid": vid, "source": r.source,
                       "points": np.round(r.points, 2).tolist(), "hold_s": r.hold_s.tolist(),
                       "seq": list(r.seqs)}, 0.0)
    total_steps = round(duration_s / dt)
    settle_steps = round(SETTLE_AFTER_ARRIVAL_S / dt)
    all_arrived_at: int | None = None
    for k in range(total_steps):
        t = k * dt
        if k % steps_per_tick == 0:
            if legs:
                table.step(slots, fleet.pos, t)
            traffic = None
            if n_air and tcfg.enabled:
                if t >= next_report:
                    next_report += TRAFFIC_REPORT_S
                    now_air = sc.traffic_starts + sc.traffic_vel * t
                    for j in range(n_air):
                        ev = report_of(int(sc.traffic_icao[j]), sc.traffic_vel[j],
                                       float(now_air[j, 2]), sc.traffic_callsigns[j])
                        if tracker.report(ev, now_air[j], t) and log is not None:
                            log.write({"type": "traffic", "icao": ev.icao,
                                       "callsign": ev.callsign, "sysid": None,
                                       "enu": now_air[j], "heading_deg": math.degrees(
                                           ev.heading_rad or 0.0),
                                       "speed_h_mps": ev.speed_h_mps, "climb_mps": ev.climb_mps,
                                       "tslc_s": 0, "flags": ev.flags}, t)
                traffic = tracker.tracks(t)
            out = planner.step(
                FleetInput(sc.ids, fleet.pos, fleet.vel, goals, travelled,
                           controllable=sc.depart_s <= t),
                tick, traffic,
            )
            v_cmd = out.v_cmd
            if legs:
                out = dataclasses.replace(out, arrived=out.arrived & table.done(slots))
                v_cmd = cap_speed(v_cmd, table.speed_mps)
            for vid, route in planner.update_guide():
                routes.setdefault(vid, route)
                if log is not None:
                    log.write({"type": "route", "sysid": vid, "id": vid, "points": route[:, :2]}, t)
            yielded |= out.yielding
            escaped |= out.escaping
            if log is not None:
                _log_tick(log, t, sc, fleet, out, prev_y, prev_e, prev_a)
            prev_y, prev_e, prev_a = out.yielding, out.escaping, out.arrived
            if out.arrived.all() and t >= sc.depart_s.max(initial=0.0):
                all_arrived_at = k if all_arrived_at is None else all_arrived_at
            else:
                all_arrived_at = None
        before = fleet.pos[:, :2].copy()
        fleet.step(v_cmd, dt)
        travelled += np.hypot(*(fleet.pos[:, :2] - before).T)
        if (k + 1) % record_every == 0:
            times.append((k + 1) * dt)
            samples.append(fleet.pos.copy())
            air.append(sc.traffic_starts + sc.traffic_vel * ((k + 1) * dt))
        if all_arrived_at is not None and k - all_arrived_at >= settle_steps:
            break
    tracks = Tracks(np.array(times), np.stack(samples), sc.ids, sc.starts, sc.goals,
                    np.stack(air) if n_air else None, sc.traffic_icao if n_air else None)
    report = compute_report(
        tracks,
        pc,
        sc.obstacles,
        shapes=sc.shapes,
        adsb=tcfg,
        extra={"yielded": [int(i) for i in sc.ids[yielded]], "escaped": [int(i) for i in sc.ids[escaped]]},
    )
    for v, y, e in zip(report["vehicles"], yielded, escaped, strict=True):
        v["yielded"] = bool(y)
        v["escaped"] = bool(e)
    return SimResult(tracks, report, yielded, escaped, routes)


def _meta(sc: Scenario, pc: PlannerConfig) -> dict[str, Any]:
    return {
        "type": "meta",
        "version": SCHEMA_VERSION,
        "source": "simulate",
        "origin": dataclasses.asdict(sc.origin),
        "planner": dataclasses.asdict(pc),
        "obstacles": [
            {"name": name, "center": c, "danger_radius_m": r}
            for name, c, r in zip(sc.obstacle_names, sc.obstacles.centers, sc.obstacles.radii,
                                  strict=True)
        ],
        "vehicles": [
            {"sysid": int(i), "start": s, "goal": g}
            for i, s, g in zip(sc.ids, sc.starts, sc.goals, strict=True)
        ],
        **shapes_meta(sc.shapes),
    }


def _log_tick(
    log: FlightLog,
    t: float,
    sc: Scenario,
    fleet: PointMassFleet,
    out: Any,
    prev_y: NDArray[np.bool_],
    prev_e: NDArray[np.bool_],
    prev_a: NDArray[np.bool_],
) -> None:
    rows = []
    for j, sysid in enumerate(sc.ids):
        rows.append(
            {
                "sysid": int(sysid),
                "pos": fleet.pos[j],
                "vel": fleet.vel[j],
                "cmd": out.v_cmd[j],
                "f_a": out.f_attract[j],
                "f_u": out.f_uav[j],
                "f_o": out.f_obstacle[j],
                "yield": bool(out.yielding[j]),
                "escape": bool(out.escaping[j]),
                "arrived": bool(out.arrived[j]),
                "state": "sim",
            }
        )
    log.write({"type": "step", "vehicles": rows}, t)
    for j, sysid in enumerate(sc.ids):
        for now, before, name in (
            (out.yielding[j], prev_y[j], "yield"),
            (out.escaping[j], prev_e[j], "escape"),
            (out.arrived[j], prev_a[j], "arrived"),
        ):
            if now and not before:
                detail = int(out.escape_target[j]) if name == "escape" else None
                log.write({"type": "event", "sysid": int(sysid), "event": name, "detail": detail}, t)
            elif before and not now and name != "arrived":
                log.write({"type": "event", "sysid": int(sysid), "event": f"{name}_end"}, t)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the command's arguments."""
    p.add_argument("file", help="scenario / config file (TOML) with a start for every vehicle")
    p.add_argument("--variant", choices=VARIANTS, default="default",
                   help="default; no-guide: the global guide off; symmetric: both UAVs always "
                   "yield; no-escape: Algorithm 2 off; paper: the equations as printed")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--log", metavar="FILE.jsonl", help="write every planner tick as JSON Lines")
    p.add_argument("--plot", metavar="FILE.png", help="draw the trajectories")


def main(args: argparse.Namespace) -> int:
    """Run the simulation and print the report (table, or JSON with --json)."""
    cfg = load_config(args.file)
    log = FlightLog(args.log) if args.log else None
    try:
        res = run_simulation(cfg, variant=args.variant, log=log)
    finally:
        if log is not None:
            log.close()
    res.report["variant"] = args.variant
    res.report["scenario"] = str(args.file)
    if args.plot:
        from companion.plot import plot_tracks

        sc = scenario_of(cfg)
        plot_tracks(res.tracks, sc.obstacles, apply_variant(cfg.planner, args.variant), args.plot,
                    title=f"{Path(args.file).stem} ({args.variant})",
                    yielded=res.yielded, escaped=res.escaped, shapes=sc.shapes, routes=res.routes,
                    legs=config_legs(cfg))
    if args.json:
        json.dump(res.report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"scenario {args.file}, variant {args.variant}")
        print(format_table(res.report))
    return 0
