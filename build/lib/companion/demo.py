"""`./scripts/demo`: the whole stack on the embedded default scenario (paper Fig. 6), no hardware.

Real processes over loopback UDP: `sitl-stub` simulates the vehicles (truth log on), and
`companion run` takes them off, flies them with the planner until all have arrived and
exits. The report is computed from the stub's true positions with the same function as
`companion simulate --json`; the plot, the truth log, the flight log and both processes'
logs stay in the output directory.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path
from typing import IO, Any

import numpy as np

from companion.config import Config, load_config
from companion.flightlog import read_flight_log
from companion.plot import plot_tracks
from companion.report import Tracks, compute_report, format_table
from companion.scenario import Scenario, scenario_of
from sitl_stub.truth import TruthTrack, read_truth_log

DEFAULT_OUT = Path("out")
STUB_READY_TIMEOUT_S = 20.0
FLIGHT_MARGIN_S = 60.0  # on top of [sim] duration_s: the stack also boots and takes off
STOP_TIMEOUT_S = 10.0
HOVER_AFTER_S = 1.0  # truth kept this long after the daemon is done
# The stack's own settings layered on the scenario: quick stub readiness, take off, exit.
STACK_SECTIONS = """
[stub]
position_estimate_s = 1.0
takeoff_ready_s = 2.0

[daemon]
auto_takeoff = true
exit_when_arrived = true
flight_log = "{flight_log}"
"""
LINK_RE = re.compile(r'^(\s*link\s*=\s*)"[^"]*"', re.MULTILINE)
TRUTH_SAMPLE_S = 0.1  # the truth log's physics steps resampled at the planner tick, as simulate


def tracks_from_truth(truth: dict[int, TruthTrack], sc: Scenario,
                      every_s: float = TRUTH_SAMPLE_S) -> Tracks:
    """The scenario's vehicles' true tracks on one time grid (NaN where a vehicle has no truth)."""
    known = [truth[int(i)] for i in sc.ids if int(i) in truth]
    if not known:
        raise ValueError("the truth log has none of the scenario's vehicles")
    t0 = min(float(tr.t[0]) for tr in known)
    t1 = max(float(tr.t[-1]) for tr in known)
    t = np.arange(t0, t1 + 1e-9, every_s)
    pos = np.full((t.shape[0], sc.ids.shape[0], 3), np.nan)
    for n, sysid in enumerate(sc.ids):
        tr = truth.get(int(sysid))
        if tr is None:
            continue
        inside = (t >= tr.t[0]) & (t <= tr.t[-1])
        for k in range(3):
            pos[inside, n, k] = np.interp(t[inside], tr.t, tr.enu[:, k])
    return Tracks(t, pos, sc.ids, sc.starts, sc.goals)


def decisions_from_flight_log(path: str | Path) -> tuple[list[int], list[int]]:
    """System ids that ever yielded and ever escaped, from a `companion run` flight log."""
    yielded: set[int] = set()
    escaped: set[int] = set()
    for rec in read_flight_log(path):
        if rec.get("type") == "event" and rec.get("sysid") is not None:
            if rec.get("event") == "yield":
                yielded.add(int(rec["sysid"]))
            elif rec.get("event") == "escape":
                escaped.add(int(rec["sysid"]))
    return sorted(yielded), sorted(escaped)


def embedded_scenario() -> Path:
    """Path of the scenario shipped inside the package."""
    return Path(str(resources.files("companion") / "data" / "demo.toml"))


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct loopback UDP ports the OS says are free right now."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def stack_config(text: str, ports: list[int], flight_log: Path) -> str:
    """The scenario with each vehicle on its own free udpout port, plus the stack's sections."""
    if re.search(r"^\s*\[(stub|daemon)\]", text, re.MULTILINE):
        raise ValueError("the scenario must not have [stub] or [daemon]: the demo sets them")
    it = iter(ports)
    out, n = LINK_RE.subn(lambda m: f'{m.group(1)}"udpout:127.0.0.1:{next(it)}"', text)
    if n != len(ports):
        raise ValueError(f"expected {len(ports)} vehicle links, found {n}")
    return out + STACK_SECTIONS.format(flight_log=flight_log.resolve().as_posix())


def _say(msg: str) -> None:
    print(f"demo: {msg}", file=sys.stderr, flush=True)


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = STOP_TIMEOUT_S) -> int:
    """SIGTERM, then SIGKILL if it does not go within ``timeout_s``; the exit status."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)


def _wait_ready(proc: subprocess.Popen[bytes], log: Path, n: int) -> None:
    """Until the stub's log has one 'vehicle N ...' line per vehicle."""
    deadline = time.monotonic() + STUB_READY_TIMEOUT_S
    while time.monotonic() < deadline:
        lines = log.read_text(errors="replace").splitlines()
        if sum(ln.startswith("vehicle ") for ln in lines) >= n:
            return
        if proc.poll() is not None:
            raise RuntimeError(f"sitl-stub exited with {proc.returncode}; see {log}")
        time.sleep(0.1)
    raise RuntimeError(f"sitl-stub not ready after {STUB_READY_TIMEOUT_S:.0f} s; see {log}")


def fly_stack(cfg_path: Path, out: Path) -> tuple[int, float]:
    """Run sitl-stub and companion run on ``cfg_path`` until the daemon exits; (its rc, seconds)."""
    cfg = load_config(cfg_path)
    truth, flight = out / "truth.jsonl", out / "flight.jsonl"
    with tempfile.TemporaryDirectory(prefix="companion-demo-") as tmp:
        run_cfg = Path(tmp) / cfg_path.name
        run_cfg.write_text(stack_config(cfg_path.read_text(encoding="utf-8"),
                                        free_udp_ports(len(cfg.vehicles)), flight),
                           encoding="utf-8")
        stub_log, daemon_log = out / "stub.log", out / "daemon.log"
        procs: list[subprocess.Popen[bytes]] = []
        files: list[IO[bytes]] = []
        try:
            files.append(stub_log.open("wb"))
            stub = subprocess.Popen(
                [sys.executable, "-m", "sitl_stub", "--config", str(run_cfg),
                 "--truth-log", str(truth)],
                stdin=subprocess.DEVNULL, stdout=files[-1], stderr=subprocess.STDOUT)
            procs.append(stub)
            _wait_ready(stub, stub_log, len(cfg.vehicles))
            _say(f"sitl-stub up ({len(cfg.vehicles)} vehicles); starting companion run")
            files.append(daemon_log.open("wb"))
            t0 = time.monotonic()
            daemon = subprocess.Popen(
                [sys.executable, "-m", "companion", "run", "--config", str(run_cfg)],
                stdin=subprocess.DEVNULL, stdout=files[-1], stderr=subprocess.STDOUT)
            procs.append(daemon)
            try:
                rc = daemon.wait(cfg.sim.duration_s + FLIGHT_MARGIN_S)
            except subprocess.TimeoutExpired:
                _say(f"not all arrived within {cfg.sim.duration_s + FLIGHT_MARGIN_S:.0f} s: stopping")
                rc = stop_process(daemon)
                rc = rc if rc != 0 else 1
            flown = time.monotonic() - t0
            time.sleep(HOVER_AFTER_S)
        finally:
            for p in reversed(procs):
                stop_process(p)
            for f in files:
                f.close()
    return rc, flown


def stack_report(cfg: Config, out: Path) -> tuple[dict[str, Any], Tracks]:
    """The report of a finished stack run in ``out``: truth log judged, decisions from the log."""
    sc = scenario_of(cfg)
    tracks = tracks_from_truth(read_truth_log(out / "truth.jsonl"), sc)
    yielded, escaped = decisions_from_flight_log(out / "flight.jsonl")
    rep = compute_report(tracks, cfg.planner, sc.obstacles,
                         extra={"yielded": yielded, "escaped": escaped})
    for v in rep["vehicles"]:
        v["yielded"] = v["id"] in yielded
        v["escaped"] = v["id"] in escaped
    return rep, tracks


def main(argv: list[str] | None = None) -> int:
    """Fly the embedded scenario on the whole stack, print the report, write the plot; 0 if safe."""
    ap = argparse.ArgumentParser(prog="demo", description=__doc__)
    ap.add_argument("--json", action="store_true", help="print only the JSON report on stdout")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="directory for the plot and logs")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    path = embedded_scenario()
    cfg = load_config(path)
    _say(f"flying {path.name} (paper Fig. 6) with sitl-stub and companion run; logs in {args.out}/")
    rc, flown = fly_stack(path, args.out)
    if rc != 0:
        _say(f"companion run exited with {rc}; see {args.out / 'daemon.log'}")
    rep, tracks = stack_report(cfg, args.out)
    rep["scenario"] = path.name
    rep["daemon_exit"] = rc
    sc = scenario_of(cfg)
    png = args.out / "demo.png"
    plot_tracks(tracks, sc.obstacles, cfg.planner, png,
                title="companion demo: paper Fig. 6 (sitl-stub + companion run, true tracks)",
                yielded=np.isin(sc.ids, rep["yielded"]), escaped=np.isin(sc.ids, rep["escaped"]))
    if args.json:
        json.dump(rep, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(f"scenario: {path.name} (paper Fig. 6), sitl-stub + companion run, "
              f"{flown:.0f} s from daemon start to all arrived")
        print(format_table(rep))
        print(f"plot: {png}   logs: {args.out}/(stub.log, daemon.log, truth.jsonl, flight.jsonl)")
    _say(f"plot written to {png}")
    s = rep["system"]
    return 0 if rc == 0 and s["all_reached"] and s["danger_entries"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
