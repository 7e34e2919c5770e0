"""Trajectory plots in the manner of the paper's figures; `companion plot LOG -o FILE.png`."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import PlannerConfig, TrafficConfig
from companion.errors import CompanionError
from companion.flightlog import read_flight_log
from companion.geometry.shapes import Shapes
from companion.planner import Obstacles
from companion.report import Tracks
from companion.scenario import shapes_from_meta

TRAFFIC_VIEW_MARGIN_M = 600.0  # aircraft tracks are drawn this far around the UAVs' area


def plot_tracks(
    tracks: Tracks,
    obstacles: Obstacles,
    cfg: PlannerConfig,
    out: str | Path,
    *,
    title: str = "",
    yielded: NDArray[np.bool_] | None = None,
    escaped: NDArray[np.bool_] | None = None,
    shapes: Shapes | None = None,
    routes: dict[int, NDArray[np.float64]] | None = None,
    legs: dict[int, list[NDArray[np.float64]]] | None = None,
) -> None:
    """Draw trajectories, starts, goals, obstacles (danger disk, warning ring), polygons, the
    fence, each vehicle's guide route and its waypoint routes (legs numbered) to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    for k in range(obstacles.m):
        c, r = obstacles.centers[k], obstacles.radii[k]
        ax.add_patch(Circle(c, r, color="0.35", alpha=0.85, zorder=1))
        ax.add_patch(
            Circle(c, r + cfg.obstacle_warning_band_m, fill=False, ls="--", color="0.5", lw=0.8)
        )
    if shapes is not None:
        for v in shapes.polygons:
            ax.add_patch(Polygon(v, closed=True, color="0.35", alpha=0.85, zorder=1))
        f = shapes.fence
        if f is not None and f.vertices is not None:
            ax.add_patch(Polygon(f.vertices, closed=True, fill=False, color="tab:red", lw=1.5,
                                 label="fence", zorder=1))
        elif f is not None and f.center is not None:
            ax.add_patch(Circle((float(f.center[0]), float(f.center[1])), f.radius_m, fill=False,
                                color="tab:red", lw=1.5,
                                label="fence", zorder=1))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n in range(tracks.pos.shape[1]):
        col = colors[n % len(colors)]
        p = tracks.pos[:, n, :2]
        ok = ~np.isnan(p[:, 0])
        label = f"UAV {int(tracks.ids[n])}"
        if yielded is not None and yielded[n]:
            label += " (yielded)"
        if escaped is not None and escaped[n]:
            label += " (escape)"
        ax.plot(p[ok, 0], p[ok, 1], color=col, lw=1.6, label=label, zorder=3)
        route = (routes or {}).get(int(tracks.ids[n]))
        if route is not None and ok.any():
            # The guide's route from where it was planned (dashed) to the goal.
            ax.plot(route[:, 0], route[:, 1], ls="--", marker=".", color=col, lw=0.9, alpha=0.8,
                    zorder=2)
        for k, pts in enumerate((legs or {}).get(int(tracks.ids[n]), [])):
            # A route given to the vehicle (config, mission, command): its points numbered by
            # leg; a later route (re-tasked) is drawn fainter than none before it.
            ax.plot(pts[:, 0], pts[:, 1], ls=":", marker="s", ms=5, color=col, lw=0.9,
                    alpha=1.0 if k == 0 else 0.6, zorder=2)
            for j, (e, nn) in enumerate(pts[:, :2].tolist()):
                ax.annotate(str(j + 1), (e, nn), textcoords="offset points", xytext=(4, 4),
                            fontsize=7, color=col, zorder=5)
        s = tracks.starts[n, :2]
        if not np.all(np.isfinite(s)) and ok.any():
            s = p[ok][0]
        ax.plot(*s, "o", color=col, ms=7, zorder=4)
        ax.plot(*tracks.goals[n, :2], "*", color=col, ms=14, mec="k", zorder=4)
        if ok.any():
            end = p[ok][-1]
            ax.add_patch(
                Circle(end, cfg.danger_radius_m, fill=False, color=col, lw=0.8, ls=":", zorder=2)
            )
    _plot_traffic(ax, tracks)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "trajectories")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _plot_traffic(ax: Any, tracks: Tracks) -> None:
    """Manned aircraft: their tracks near the UAVs, and the protection radius at the closest one."""
    from matplotlib.patches import Circle

    air = tracks.traffic
    if air is None or not air.shape[1]:
        return
    uav = tracks.pos[:, :, :2].reshape(-1, 2)
    uav = uav[~np.isnan(uav[:, 0])]
    if not uav.size:
        return
    lo, hi = uav.min(axis=0) - TRAFFIC_VIEW_MARGIN_M, uav.max(axis=0) + TRAFFIC_VIEW_MARGIN_M
    icao = tracks.traffic_icao if tracks.traffic_icao is not None else np.arange(air.shape[1])
    for k in range(air.shape[1]):
        a = air[:, k, :2]
        near = ~np.isnan(a[:, 0]) & np.all((a >= lo) & (a <= hi), axis=1)
        if not near.any():
            continue
        ax.plot(a[near, 0], a[near, 1], color="0.35", lw=1.2, ls="-.",
                label=f"aircraft {int(icao[k]):06X}", zorder=2)
        d = np.hypot(*(tracks.pos[:, :, :2] - a[:, None, :]).transpose(2, 0, 1))
        d = np.where(np.isnan(d), np.inf, d).min(axis=1)
        j = int(np.argmin(d))
        ax.add_patch(Circle((float(a[j, 0]), float(a[j, 1])), TrafficConfig().protect_horizontal_m,
                            fill=False, color="0.35", lw=0.8, ls="--", zorder=1))


def _traffic_from_log(path: str | Path, times: NDArray[np.float64]) -> tuple[
        NDArray[np.float64] | None, NDArray[np.int64] | None]:
    """The `traffic` records of a flight log interpolated at ``times`` (T, K, 3), ICAO (K,)."""
    seen: dict[int, list[tuple[float, list[float]]]] = {}
    for rec in read_flight_log(path):
        if rec.get("type") == "traffic" and rec.get("enu"):
            e = [np.nan if x is None else float(x) for x in rec["enu"]]
            seen.setdefault(int(rec["icao"]), []).append((float(rec["t"]), e))
    if not seen or not times.size:
        return None, None
    icao = np.array(sorted(seen), dtype=np.int64)
    out = np.full((times.shape[0], icao.shape[0], 3), np.nan)
    for k, i in enumerate(icao.tolist()):
        rows = sorted(seen[i])
        t = np.array([r[0] for r in rows])
        p = np.array([r[1] for r in rows])
        for c in range(3):
            out[:, k, c] = np.interp(times, t, p[:, c], left=np.nan, right=np.nan)
    return out, icao


def _vid(rec: dict[str, Any]) -> int:
    """A vehicle's id in a log record: ``id`` (unique), else ``sysid`` (older logs, simulate)."""
    return int(rec["id"] if rec.get("id") is not None else rec["sysid"])


def routes_from_log(path: str | Path) -> dict[int, NDArray[np.float64]]:
    """Each vehicle's first guide route in a flight log (``route`` records)."""
    out: dict[int, NDArray[np.float64]] = {}
    for rec in read_flight_log(path):
        if rec.get("type") == "route" and rec.get("points"):
            out.setdefault(_vid(rec), np.asarray(rec["points"], dtype=np.float64).reshape(-1, 2))
    return out


def legs_from_log(path: str | Path) -> dict[int, list[NDArray[np.float64]]]:
    """Every route of more than one point given to each vehicle (``legs`` records), in order."""
    out: dict[int, list[NDArray[np.float64]]] = {}
    for rec in read_flight_log(path):
        if rec.get("type") == "legs" and len(rec.get("points") or []) > 1:
            out.setdefault(_vid(rec), []).append(
                np.asarray(rec["points"], dtype=np.float64).reshape(-1, 3))
    return out


def tracks_from_log(path: str | Path) -> tuple[Tracks, Obstacles, PlannerConfig, dict[str, Any]]:
    """Rebuild tracks, obstacles and planner config from a flight log."""
    meta: dict[str, Any] | None = None
    times: list[float] = []
    rows: list[dict[int, list[float]]] = []
    for rec in read_flight_log(path):
        if rec.get("type") == "meta" and meta is None:
            meta = rec
        elif rec.get("type") == "step":
            times.append(float(rec["t"]))
            rows.append({_vid(v): v["pos"] for v in rec.get("vehicles", []) if v.get("pos")})
    if meta is None:
        raise CompanionError(f"{path}: not a flight log (no meta record)")
    ids = [_vid(v) for v in meta.get("vehicles", [])]
    for r in rows:
        for i in r:
            if i not in ids:
                ids.append(i)
    pos = np.full((len(times), len(ids), 3), np.nan)
    col = {i: k for k, i in enumerate(ids)}
    for t_i, r in enumerate(rows):
        for i, p in r.items():
            pos[t_i, col[i]] = [np.nan if x is None else x for x in p]
    vmeta = {_vid(v): v for v in meta.get("vehicles", [])}

    def vec(i: int, key: str) -> list[float]:
        v = vmeta.get(i, {}).get(key)
        return [np.nan] * 3 if v is None else [np.nan if x is None else float(x) for x in v]

    starts = np.array([vec(i, "start") for i in ids]).reshape(-1, 3)
    goals = np.array([vec(i, "goal") for i in ids]).reshape(-1, 3)
    obs = meta.get("obstacles", [])
    obstacles = Obstacles(
        np.array([o["center"][:2] for o in obs]).reshape(-1, 2),
        np.array([o["danger_radius_m"] for o in obs]),
    )
    pmeta = meta.get("planner", {})
    fields = PlannerConfig.__dataclass_fields__
    cfg = PlannerConfig(**{k: v for k, v in pmeta.items() if k in fields})
    t_arr = np.array(times)
    air, icao = _traffic_from_log(path, t_arr)
    tracks = Tracks(t_arr, pos, np.array(ids, dtype=np.int64), starts, goals, air, icao)
    return tracks, obstacles, cfg, meta


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the command's arguments."""
    p.add_argument("log", help="flight log (JSON Lines) from `companion run` or `simulate --log`")
    p.add_argument("-o", "--output", required=True, metavar="FILE.png")


def main(args: argparse.Namespace) -> int:
    """Draw the log."""
    try:
        tracks, obstacles, cfg, meta = tracks_from_log(args.log)
    except OSError as exc:
        raise CompanionError(f"{args.log}: cannot read: {exc.strerror}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise CompanionError(f"{args.log}: malformed flight log ({exc})") from None
    title = f"{Path(args.log).name} ({meta.get('source', '')})"
    plot_tracks(tracks, obstacles, cfg, args.output, title=title, shapes=shapes_from_meta(meta),
                routes=routes_from_log(args.log), legs=legs_from_log(args.log))
    print(args.output)
    return 0
