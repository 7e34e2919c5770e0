"""The daemon's flight-log records (docs/flight-log.md): meta, legs and step columns, built from
the config, the fleet's routes and one tick's planner input and output."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import Config, link_key
from companion.fleet import Snapshot, Vehicle
from companion.flightlog import SCHEMA_VERSION
from companion.geodesy import EnuFrame
from companion.mission.route import RouteTable
from companion.planner import PlanOutput
from companion.scenario import shapes_meta, shapes_of

PREVIOUS_LOG_SUFFIX = ".1"  # the flight log of the run before (kept once, on start)


def keep_previous_log(path: Path) -> None:
    """Move a non-empty log to ``<name>.1``: a restart after a crash must not overwrite it."""
    if path.exists() and path.stat().st_size:
        os.replace(path, path.with_name(path.name + PREVIOUS_LOG_SUFFIX))


def meta_record(cfg: Config, frame: EnuFrame | None) -> dict[str, Any]:
    """The ``meta`` record at t = 0: origin, planner gains, obstacles, vehicles, shapes."""

    def enu(p: Any) -> Any:
        if p is None or (p.enu is None and p.geo is None):
            return None
        if p.enu is not None:
            return list(p.enu)
        return frame.point(p.geo).tolist() if frame is not None else None

    return {
        "type": "meta", "version": SCHEMA_VERSION, "source": "run",
        "origin": dataclasses.asdict(cfg.origin) if cfg.origin else None,
        "planner": dataclasses.asdict(cfg.planner),
        "obstacles": [{"name": o.name, "center": (enu(o.center) or [0, 0])[:2],
                       "danger_radius_m": o.danger_radius_m} for o in cfg.obstacles],
        "vehicles": [{"sysid": v.system_id, "id": vid, "link": link_key(v.link),
                      "start": enu(v.start), "goal": enu(v.goal)}
                     for v, vid in zip(cfg.vehicles, cfg.vehicle_ids(), strict=True)],
        **(shapes_meta(shapes_of(cfg, frame)) if frame is not None else {}),
    }


def legs_records(routes: RouteTable, by_slot: Sequence[Vehicle],
                 slots: Sequence[int]) -> Iterator[dict[str, Any]]:
    """One ``legs`` record per given slot that has a route."""
    for s in slots:
        r = routes.routes[s]
        if r is not None:
            yield {"type": "legs", "id": by_slot[s].vid, "source": r.source,
                   "points": np.round(r.points, 2).tolist(), "hold_s": r.hold_s.tolist(),
                   "seq": list(r.seqs)}


def step_columns(snap: Snapshot, out: PlanOutput | None, sent: list[bool]
                 ) -> tuple[list[int], list[int], np.ndarray[Any, Any], list[bool],
                            list[tuple[bool, bool, bool]], list[str]]:
    """FlightLog.write_step's columns (after the time) for one tick; ``sent``: per row, a
    setpoint went out this tick (ignored without a planner output)."""
    vs = snap.vehicles
    n = len(vs)
    if out is None:
        z = np.full((n, 3), np.nan)
        forces, yielding, escaping = (z, z, z), [False] * n, [False] * n
        sent = [False] * n
        cmd = z
    else:
        forces = (out.f_attract, out.f_uav, out.f_obstacle)
        yielding, escaping = out.yielding.tolist(), out.escaping.tolist()
        cmd = out.v_cmd
    floats = np.hstack([snap.pos, snap.vel, cmd, *forces, snap.travelled_m[:, None]])
    return ([v.sysid for v in vs], [v.vid for v in vs], floats, sent,
            [(yielding[j], escaping[j], v.arrived) for j, v in enumerate(vs)],
            [v.state.value for v in vs])
