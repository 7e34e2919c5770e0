"""Flight metrics from sampled trajectories: the report of `simulate --json` and of the demo.

The same function judges an in-process simulation and a stub's truth log, so a figure
means the same thing wherever it comes from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import PlannerConfig, TrafficConfig
from companion.geometry.shapes import ShapeIndex, Shapes
from companion.planner import Obstacles

FloatArray = NDArray[np.float64]

TURN_SAMPLE_S = 0.1  # headings are compared over this spacing (planner tick), not per step
MOVING_MIN_STEP_M = 0.05  # segments shorter than this carry no heading
REACHED_FACTOR = 2.0  # ends within this many arrival tolerances of the goal: reached


@dataclass(frozen=True)
class Tracks:
    """Sampled horizontal-plane trajectories: t (T,), pos (T, N, 3) ENU, NaN where unknown."""

    t: FloatArray
    pos: FloatArray
    ids: NDArray[np.int64]
    starts: FloatArray  # (N, 3)
    goals: FloatArray  # (N, 3)
    # Manned aircraft sampled at the same times: (T, K, 3) ENU, and their ICAO addresses.
    traffic: FloatArray | None = None
    traffic_icao: NDArray[np.int64] | None = None


def _cross_track(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance of points p (T, 2) from the segment a-b."""
    ab = b - a
    L2 = float(ab @ ab)
    if L2 < 1e-12:
        return np.asarray(np.hypot(p[:, 0] - a[0], p[:, 1] - a[1]))
    u = np.clip(((p - a) @ ab) / L2, 0.0, 1.0)
    q = a + u[:, None] * ab
    return np.asarray(np.hypot(p[:, 0] - q[:, 0], p[:, 1] - q[:, 1]))


def _entries(inside: NDArray[np.bool_]) -> int:
    """Number of outside -> inside transitions along axis 0 (a start inside counts once)."""
    if inside.shape[0] == 0:
        return 0
    prev = np.concatenate([np.zeros((1, *inside.shape[1:]), dtype=bool), inside[:-1]], axis=0)
    return int(np.count_nonzero(inside & ~prev))


def _nan_or(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 3)


def compute_report(
    tracks: Tracks,
    cfg: PlannerConfig,
    obstacles: Obstacles,
    *,
    shapes: Shapes | None = None,
    extra: dict[str, Any] | None = None,
    adsb: TrafficConfig | None = None,
) -> dict[str, Any]:
    """Return the report dict: ``vehicles`` (per-vehicle metrics) and ``system`` totals.

    A danger entry is a UAV pair closer than r_u horizontally and than the vertical danger
    band in height, a UAV inside an obstacle's danger disk or polygon, or a UAV outside the
    fence; the clearance counts polygons and the fence too. The separation is the horizontal
    distance of pairs within the vertical band (pairs in different layers pass over each
    other). With aircraft in ``tracks``, an entry into an aircraft's protection volume
    (``adsb``'s distances, horizontal and vertical) is a traffic entry; it counts as danger.
    """
    t, pos = tracks.t, tracks.pos
    T, N = pos.shape[0], pos.shape[1]
    xy = pos[:, :, :2]
    zz = pos[:, :, 2]
    band = cfg.vertical_danger_band_m
    r_u = cfg.danger_radius_m
    tol = cfg.arrival_tolerance_m

    # Pairwise separation at every sample (NaN-aware).
    sep_min = np.full(N, np.inf)
    uav_entries = 0
    if N >= 2:
        iu, ju = np.triu_indices(N, 1)
        chunk = max(1, 2_000_000 // max(1, iu.size))
        inside_prev = np.zeros(iu.size, dtype=bool)
        for s in range(0, T, chunk):
            seg = xy[s : s + chunk]
            d = np.hypot(seg[:, iu, 0] - seg[:, ju, 0], seg[:, iu, 1] - seg[:, ju, 1])
            zs = zz[s : s + chunk]
            # Pairs apart by the vertical band or more are in different layers: no danger.
            layered = np.abs(zs[:, iu] - zs[:, ju]) >= band
            dm = np.where(np.isnan(d) | layered, np.inf, d)
            per_pair = dm.min(axis=0)
            np.minimum.at(sep_min, iu, per_pair)
            np.minimum.at(sep_min, ju, per_pair)
            inside = dm < r_u
            full = np.concatenate([inside_prev[None], inside], axis=0)
            uav_entries += int(np.count_nonzero(full[1:] & ~full[:-1]))
            inside_prev = inside[-1]

    # Clearance to obstacle danger disks.
    clear_min = np.full(N, np.inf)
    obs_entries = 0
    if obstacles.m:
        for k in range(obstacles.m):
            c = obstacles.centers[k]
            d = np.hypot(xy[:, :, 0] - c[0], xy[:, :, 1] - c[1]) - obstacles.radii[k]
            dm = np.where(np.isnan(d), np.inf, d)
            clear_min = np.minimum(clear_min, dm.min(axis=0))
            obs_entries += _entries(dm < 0.0)
    has_shapes = shapes is not None and not shapes.empty
    if shapes is not None and has_shapes:
        index = ShapeIndex(shapes)
        flat = xy.reshape(-1, 2)
        ok = ~np.isnan(flat[:, 0])
        c = np.full(flat.shape[0], np.inf)
        c[ok] = index.min_clearance(flat[ok])
        c = c.reshape(T, N)
        clear_min = np.minimum(clear_min, c.min(axis=0))
        obs_entries += _entries(c < 0.0)
    judged = bool(obstacles.m) or has_shapes
    traffic_rows, traffic_entries = _traffic_judge(tracks, adsb or TrafficConfig())

    vehicles: list[dict[str, Any]] = []
    path_total = 0.0
    turn_total = 0.0
    for n in range(N):
        p = xy[:, n]
        ok = ~np.isnan(p[:, 0])
        pv, tv = p[ok], t[ok]
        goal = tracks.goals[n, :2]
        start = tracks.starts[n, :2] if np.all(np.isfinite(tracks.starts[n, :2])) else (
            pv[0] if pv.shape[0] else goal
        )
        seg = np.diff(pv, axis=0)
        steps = np.hypot(seg[:, 0], seg[:, 1]) if seg.size else np.zeros(0)
        path = float(steps.sum())
        # Headings from samples spaced about TURN_SAMPLE_S apart.
        turn = 0.0
        if tv.shape[0] > 2:
            dt = float(np.median(np.diff(tv))) or TURN_SAMPLE_S
            stride = max(1, round(TURN_SAMPLE_S / dt))
            q = pv[::stride]
            sq = np.diff(q, axis=0)
            moving = np.hypot(sq[:, 0], sq[:, 1]) > MOVING_MIN_STEP_M * stride
            h = np.arctan2(sq[moving, 1], sq[moving, 0])
            if h.size > 1:
                dh = (np.diff(h) + math.pi) % (2 * math.pi) - math.pi
                turn = float(np.abs(dh).sum())
        dgoal = np.hypot(pv[:, 0] - goal[0], pv[:, 1] - goal[1]) if pv.size else np.zeros(0)
        within = np.nonzero(dgoal <= tol)[0]
        reached = bool(within.size and dgoal[-1] <= REACHED_FACTOR * tol)
        ttg = float(tv[within[0]] - t[0]) if within.size else math.nan
        xt = float(_cross_track(pv, start, goal).max()) if pv.size else math.nan
        vehicles.append(
            {
                "id": int(tracks.ids[n]),
                "reached_goal": reached,
                "time_to_goal_s": _nan_or(ttg) if reached else None,
                "path_length_m": round(path, 3),
                "straight_line_m": round(float(np.hypot(*(goal - start))), 3),
                "turn_total_rad": round(turn, 4),
                "max_cross_track_m": _nan_or(xt),
                "min_separation_m": _nan_or(float(sep_min[n])) if N >= 2 else None,
                "min_obstacle_clearance_m": _nan_or(float(clear_min[n])) if judged else None,
            }
        )
        path_total += path
        turn_total += turn

    w = cfg.turn_energy_weight_m_per_rad
    system: dict[str, Any] = {
        "all_reached": all(v["reached_goal"] for v in vehicles),
        "min_separation_m": _nan_or(float(sep_min.min())) if N >= 2 else None,
        "min_obstacle_clearance_m": _nan_or(float(clear_min.min())) if judged else None,
        "danger_entries": uav_entries + obs_entries + traffic_entries,
        "danger_entries_uav": uav_entries,
        "danger_entries_obstacle": obs_entries,
        "path_length_m": round(path_total, 3),
        "turn_total_rad": round(turn_total, 4),
        "energy": round(path_total + w * turn_total, 3),
        "energy_turn_weight_m_per_rad": w,
        "duration_s": round(float(t[-1] - t[0]), 3) if T else 0.0,
    }
    if traffic_rows is not None:
        system["danger_entries_traffic"] = traffic_entries
        system["min_traffic_distance_m"] = _nan_or(
            min((r["min_horizontal_m"] or math.inf for r in traffic_rows), default=math.inf))
    out: dict[str, Any] = {"vehicles": vehicles, "system": system}
    if traffic_rows is not None:
        out["traffic"] = traffic_rows
    if extra:
        out.update(extra)
    return out


def _traffic_judge(tracks: Tracks, adsb: TrafficConfig) -> tuple[list[dict[str, Any]] | None, int]:
    """Per aircraft: protection-volume entries and the closest horizontal distance in it.

    The closest distance counts samples within the vertical protection distance only (an
    aircraft 150 m above is no threat however close it passes over). None without aircraft.
    """
    tr = tracks.traffic
    if tr is None or tr.shape[1] == 0:
        return None, 0
    icao = tracks.traffic_icao if tracks.traffic_icao is not None else np.arange(tr.shape[1])
    pos = tracks.pos
    rows: list[dict[str, Any]] = []
    total = 0
    for k in range(tr.shape[1]):
        a = tr[:, k, :]
        h = np.hypot(pos[:, :, 0] - a[:, None, 0], pos[:, :, 1] - a[:, None, 1])
        v = np.abs(pos[:, :, 2] - a[:, None, 2])
        level = v < adsb.protect_vertical_m
        hm = np.where(level & ~np.isnan(h), h, np.inf)
        entries = _entries(hm < adsb.protect_horizontal_m)
        total += entries
        vm = np.where(np.isnan(v), np.inf, v)
        rows.append({"icao": int(icao[k]), "entries": entries,
                     "min_horizontal_m": _nan_or(float(hm.min(initial=np.inf))),
                     "min_vertical_m": _nan_or(float(vm.min(initial=np.inf)))})
    return rows, total


def format_table(report: dict[str, Any]) -> str:
    """A readable table of the report for terminals."""
    head = (
        f"{'id':>4} {'reached':>7} {'t_goal_s':>9} {'path_m':>9} {'turn_rad':>9} "
        f"{'xtrack_m':>9} {'min_sep_m':>9} {'min_clr_m':>9}"
    )
    lines = [head, "-" * len(head)]

    def f(v: Any) -> str:
        return "-" if v is None else (f"{v:.1f}" if isinstance(v, float) else str(v))

    for v in report["vehicles"]:
        lines.append(
            f"{v['id']:>4} {('yes' if v['reached_goal'] else 'NO'):>7} {f(v['time_to_goal_s']):>9} "
            f"{f(v['path_length_m']):>9} {v['turn_total_rad']:>9.2f} {f(v['max_cross_track_m']):>9} "
            f"{f(v['min_separation_m']):>9} {f(v['min_obstacle_clearance_m']):>9}"
        )
    s = report["system"]
    lines.append("-" * len(head))
    lines.append(
        f"all reached: {'yes' if s['all_reached'] else 'NO'}   danger entries: {s['danger_entries']}"
        f"   min separation: {f(s['min_separation_m'])} m   min clearance: "
        f"{f(s['min_obstacle_clearance_m'])} m"
    )
    lines.append(
        f"path: {s['path_length_m']:.1f} m   turn: {s['turn_total_rad']:.2f} rad   "
        f"energy: {s['energy']:.1f} (w = {s['energy_turn_weight_m_per_rad']:g} m/rad)"
    )
    return "\n".join(lines)
