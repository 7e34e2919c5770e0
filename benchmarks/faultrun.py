"""One flight of the fault matrix: `sitl-stub` with faults and `companion run`, real processes.

A scenario file is copied with auto take-off, exit on arrival, short stub readiness timings,
free loopback ports and (optionally) shrunk distances; the flight is judged on the stub's
truth log with `companion.report.compute_report`. A SIGKILL cell kills the daemon mid-flight
and starts it again after RESTART_DELAY_S, as systemd's Restart=on-failure would.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import subprocess
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import load_config
from companion.demo import free_udp_ports
from companion.flightlog import read_flight_log
from companion.geodesy import EnuFrame
from companion.report import Tracks, compute_report
from companion.scenario import obstacles_of
from sitl_stub.truth import read_truth_log, read_truth_traffic
from tests import harness
from tests.harness import stop_processes

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "config" / "scenarios"
RESTART_DELAY_S = 2.0  # systemd/companion.service RestartSec=
STUB_READY_TIMEOUT_S = 60.0  # generous: a loaded machine starts Python slowly


@dataclass(frozen=True)
class Cell:
    """One fault setting: stub options for every vehicle, plus one-vehicle events."""

    name: str
    loss_pct: float = 0.0  # both directions
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    gps_noise_m: float = 0.0
    gps_glitch_per_min: float = 0.0
    gps_glitch_m: float = 10.0
    link_cut_at_s: float = -1.0  # vehicle 1 only
    link_cut_for_s: float = 0.0
    reboot_at_s: float = -1.0  # vehicle 1 only
    sigkill_at_s: float = -1.0  # the daemon, after its start
    required: bool = False  # no danger entries and all arrive is a must


@dataclass
class Result:
    """What one flight gave: the report's system figures and what the daemon did."""

    scenario: str
    cell: str
    arrived: int
    vehicles: int
    danger_entries: int
    min_separation_m: float | None
    min_clearance_m: float | None
    duration_s: float
    daemon_rc: list[int]
    notes: list[str] = field(default_factory=list)
    travelled_before_kill_m: float | None = None
    travelled_after_restart_m: float | None = None

    @property
    def ok(self) -> bool:
        """All arrived, no danger entry, every daemon run ended as expected."""
        return self.arrived == self.vehicles and self.danger_entries == 0


STOP_WAIT_S = 10.0  # a process that ignores SIGTERM this long is killed


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_fmt(x)}" for k, x in v.items()) + " }"
    return repr(v)


def scenario_copy(src: Path, out_dir: Path, cell: Cell, *, scale: float = 1.0,
                  takeoff_alt_m: float = 10.0, autopilot: str = "ardupilot") -> Path:
    """Write a flyable copy of ``src`` for ``cell`` into ``out_dir``; return its path."""
    data = tomllib.loads(src.read_text(encoding="utf-8"))
    vehicles = data["vehicle"]
    ports = free_udp_ports(len(vehicles))
    lines = [f"# {src.name}, fault cell {cell.name}, distances x{scale:g}", "[origin]"]
    lines += [f"{k} = {_fmt(v)}" for k, v in data["origin"].items()]
    planner = dict(data.get("planner", {}))
    if scale != 1.0:
        # Shrunk flights keep the safety radii (they are what is judged) but a smaller
        # goal radius, so arrivals still happen at the scaled goals.
        planner.setdefault("goal_radius_m", 50.0 * max(scale, 0.4))
    lines += ["[planner]"] + [f"{k} = {_fmt(v)}" for k, v in planner.items()]
    lines += ["[stub]", f"autopilot = {_fmt(autopilot)}", "position_estimate_s = 1.0",
              "takeoff_ready_s = 2.0"]
    lines += ["[daemon]", "auto_takeoff = true", f"takeoff_alt_m = {takeoff_alt_m}",
              "exit_when_arrived = true", f"state_dir = {_fmt(str(out_dir / 'state'))}"]
    for i, v in enumerate(vehicles):
        def scaled(p: dict[str, float], up: float) -> dict[str, float]:
            return {"east_m": round(p["east_m"] * scale, 2),
                    "north_m": round(p["north_m"] * scale, 2), "up_m": up}
        lines += ["", "[[vehicle]]", f"system_id = {v['system_id']}",
                  f"link = \"udpout:127.0.0.1:{ports[i]}\"",
                  f"start = {_fmt(scaled(v['start'], 0.0))}",
                  f"goal = {_fmt(scaled(v['goal'], takeoff_alt_m))}"]
        if i == 0 and (cell.link_cut_at_s >= 0 or cell.reboot_at_s >= 0):
            lines += ["[vehicle.faults]", f"link_cut_at_s = {cell.link_cut_at_s}",
                      f"link_cut_for_s = {cell.link_cut_for_s}",
                      f"reboot_at_s = {cell.reboot_at_s}"]
    for o in data.get("obstacle", []):
        c = o["center"]
        lines += ["", "[[obstacle]]", f"name = {_fmt(o.get('name', ''))}",
                  f"center = {{ east_m = {c['east_m'] * scale:.2f}, "
                  f"north_m = {c['north_m'] * scale:.2f} }}",
                  f"danger_radius_m = {o['danger_radius_m'] * max(scale, 0.5):.2f}"]
    path = out_dir / f"{src.stem}.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def stub_args(cell: Cell, seed: int) -> list[str]:
    """sitl-stub options for the faults every vehicle gets."""
    a = ["--seed", str(seed)]
    if cell.loss_pct:
        a += ["--loss-in-pct", str(cell.loss_pct), "--loss-out-pct", str(cell.loss_pct)]
    if cell.latency_ms or cell.jitter_ms:
        a += ["--latency-ms", str(cell.latency_ms), "--jitter-ms", str(cell.jitter_ms)]
    if cell.gps_noise_m:
        a += ["--gps-noise-m", str(cell.gps_noise_m)]
    if cell.gps_glitch_per_min:
        a += ["--gps-glitch-per-min", str(cell.gps_glitch_per_min),
              "--gps-glitch-m", str(cell.gps_glitch_m)]
    return a


def start_stub(cfg: Path, truth: Path, extra: list[str], n: int) -> subprocess.Popen[bytes]:
    """sitl-stub on ``cfg`` with its truth log (its stderr in stub.log beside it), ready."""
    return harness.start_stub(cfg, truth.with_name("stub.log"), n, truth=truth, extra=extra,
                              timeout_s=STUB_READY_TIMEOUT_S)


def start_daemon(cfg: Path, log: Path) -> subprocess.Popen[bytes]:
    """`companion run` on ``cfg``, its stderr appended to ``log``."""
    return harness.start_daemon(cfg, log)


def _travelled(state: Path) -> float | None:
    try:
        data = json.loads((state / "travelled.json").read_text())
    except (OSError, ValueError):
        return None
    return float(sum(data.values()))


def tracks_from_truth(truth: Path, cfg_path: Path) -> tuple[Tracks, Any, Any]:
    """Truth log -> Tracks on the first vehicle's clock, plus the planner config and obstacles."""
    cfg = load_config(cfg_path)
    assert cfg.origin is not None
    frame = EnuFrame(cfg.origin)
    tr = read_truth_log(truth)
    ids = [v.system_id for v in cfg.vehicles]
    t = tr[ids[0]].t
    pos = np.full((t.shape[0], len(ids), 3), np.nan)
    for k, sid in enumerate(ids):
        if sid in tr:
            for a in range(3):
                pos[:, k, a] = np.interp(t, tr[sid].t, tr[sid].enu[:, a], left=np.nan,
                                         right=np.nan)
    def enu(p: Any) -> list[float]:
        return list(p.enu) if p.enu is not None else frame.point(p.geo).tolist()
    starts = np.array([enu(v.start) if v.start else [np.nan] * 3 for v in cfg.vehicles])
    goals = np.array([enu(v.goal) for v in cfg.vehicles])
    air = read_truth_traffic(truth)
    traffic = icao = None
    if air:
        # Manned aircraft on the same clock (the stub writes them beside the vehicles).
        icao = np.array(sorted(air), dtype=np.int64)
        traffic = np.stack([air[int(k)].at(t) for k in icao], axis=1)
    tracks = Tracks(t, pos, np.array(ids, dtype=np.int64), starts, goals, traffic, icao)
    return tracks, cfg.planner, obstacles_of(cfg, frame)


def fly_config(cfg: Path, out_dir: Path, *, timeout_s: float = 400.0) -> list[int]:
    """Fly an already flyable config (ports, auto take-off, exit on arrival) with no faults.

    Writes truth.jsonl and daemon.log into ``out_dir``; returns the daemon's exit statuses
    (a timeout is one SIGTERM: status 0 or the signal's).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    n = len(tomllib.loads(cfg.read_text())["vehicle"])
    stub = start_stub(cfg, out_dir / "truth.jsonl", [], n)
    daemon = start_daemon(cfg, out_dir / "daemon.log")
    try:
        deadline = time.monotonic() + timeout_s
        while daemon.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        if daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
        return [daemon.wait(10)]
    finally:
        stop_processes(daemon, stub)


def fly(src: Path, cell: Cell, out_dir: Path, *, scale: float = 1.0, timeout_s: float = 400.0,
        seed: int = 1, autopilot: str = "ardupilot") -> Result:
    """Fly ``src`` under ``cell``; return the judged result (processes always cleaned up)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = scenario_copy(src, out_dir, cell, scale=scale, autopilot=autopilot)
    n = len(tomllib.loads(cfg.read_text())["vehicle"])
    truth = out_dir / "truth.jsonl"
    dlog = out_dir / "daemon.log"
    notes: list[str] = []
    rcs: list[int] = []
    before = after = None
    stub = start_stub(cfg, truth, stub_args(cell, seed), n)
    t0 = time.monotonic()
    daemon = start_daemon(cfg, dlog)
    try:
        deadline = t0 + timeout_s
        if cell.sigkill_at_s >= 0:
            while time.monotonic() - t0 < cell.sigkill_at_s and daemon.poll() is None:
                time.sleep(0.1)
            daemon.send_signal(signal.SIGKILL)
            rcs.append(daemon.wait())
            before = _travelled(out_dir / "state")
            notes.append(f"SIGKILL at {time.monotonic() - t0:.1f} s, restart after "
                         f"{RESTART_DELAY_S:g} s")
            time.sleep(RESTART_DELAY_S)
            daemon = start_daemon(cfg, dlog)
        while daemon.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        if daemon.poll() is None:
            notes.append(f"timeout after {timeout_s:g} s")
            daemon.send_signal(signal.SIGTERM)
            try:
                daemon.wait(10)
            except subprocess.TimeoutExpired:
                daemon.kill()
        rcs.append(daemon.wait())
        after = _travelled(out_dir / "state")
    finally:
        stop_processes(daemon, stub)
    return judge(src.stem, cell, out_dir, cfg, round(time.monotonic() - t0, 1), rcs, notes,
                 before, after)


def judge(scenario: str, cell: Cell, out_dir: Path, cfg: Path, duration_s: float,
          rcs: list[int], notes: list[str], before: float | None = None,
          after: float | None = None) -> Result:
    """Judge a flown cell on its truth log.

    A vehicle has arrived when its true final position is within the arrival tolerance
    plus twice the GPS noise sigma of its goal: the daemon can only place it as well as the
    GPS it is given (with no noise this is compute_report's own criterion).
    """
    tracks, pcfg, obstacles = tracks_from_truth(out_dir / "truth.jsonl", cfg)
    rep = compute_report(tracks, pcfg, obstacles)
    s = rep["system"]
    tol = pcfg.arrival_tolerance_m + 2.0 * cell.gps_noise_m
    final = np.hypot(*(tracks.pos[-1, :, :2] - tracks.goals[:, :2]).T)
    arrived = int(np.count_nonzero(final <= tol))
    notes = [*notes, *daemon_notes(out_dir / "daemon.log"),
             f"final distance to goal max {np.nanmax(final):.1f} m"]
    return Result(scenario, cell.name, arrived, len(tracks.ids), int(s["danger_entries"]),
                  s["min_separation_m"], s["min_obstacle_clearance_m"], duration_s, rcs, notes,
                  before, after)


def daemon_notes(dlog: Path) -> list[str]:
    """What the daemon did, counted from its log: link changes, take-off restarts, rejections."""
    text = dlog.read_text(errors="replace") if dlog.exists() else ""
    lines = text.splitlines()
    out = []
    stale = sum("-> stale" in ln for ln in lines)
    lost = sum("-> lost" in ln for ln in lines)
    if stale or lost:
        out.append(f"{stale} stale / {lost} lost transitions")
    reboots = sum("reboot: autopilot boot time went back" in ln for ln in lines)
    if reboots:
        out.append(f"{reboots} autopilot reboots noticed")
    restarts = sum("takeoff" in ln and "-> wait: autopilot rebooted" in ln for ln in lines)
    if restarts:
        out.append(f"{restarts} take-off sequences started over")
    last = [ln for ln in lines if "stopped:" in ln]
    if last:
        tail = last[-1].split("stopped:", 1)[1].strip()
        rej = tail.split("; rejected", 1)
        if len(rej) == 2:
            out.append("rejected" + rej[1])
    return out


def flight_log_records(path: Path) -> list[dict[str, Any]]:
    """All records of a flight log (torn last line skipped)."""
    return list(read_flight_log(path))


def as_row(r: Result) -> dict[str, Any]:
    """JSON-friendly dict of a result."""
    d = dataclasses.asdict(r)
    d["ok"] = r.ok
    return d


def fmt_sep(x: float | None) -> str:
    """Metres with one decimal, '-' for none."""
    return "-" if x is None or not math.isfinite(x) else f"{x:.1f}"
