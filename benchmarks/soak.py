"""`scripts/soak`: N stub vehicles flying back and forth for a long time; RSS, fds, tick times.

The daemon runs as a real process under a NOTIFY_SOCKET like systemd's; every
SAMPLE_PERIOD_S we read its RSS and open descriptors from /proc and its tick-time
percentiles from the latest STATUS=. The goals swap (config rewritten, SIGHUP) each time
every vehicle has arrived, so the fleet flies repeated legs for as long as the soak lasts.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from benchmarks.faultrun import start_stub
from benchmarks.progress import Progress
from companion.demo import free_udp_ports
from tests.harness import stop_processes

SAMPLE_PERIOD_S = 2.0
LEG_M = 150.0
# Goals must be more than r_u + t (65 m at the defaults) apart, or a vehicle holding on its
# goal walls in a neighbour's (docs/tuning.md, rule 6); 80 m keeps the neighbours inside
# each other's 100 m warning band, so the planner is busy the whole time.
GRID_M = 80.0
LEG_TIMEOUT_S = 180.0  # a leg not finished by then is swapped anyway (and counted)
STATUS_TIMEOUT_S = 30.0  # the daemon sends STATUS= every few seconds once it runs


@dataclass
class Sample:
    """One observation of the daemon process."""

    t_s: float
    rss_kb: int
    fds: int
    tick_p50_ms: float
    tick_p99_ms: float
    ticks: int
    overruns: int
    legs: int
    legs_timed_out: int


def config(n: int, ports: list[int], flip: bool, state: Path) -> str:
    """Soak scenario: n vehicles on a grid, goals LEG_M north or back home."""
    lines = ["[origin]", "lat_deg = -35.363261", "lon_deg = 149.165230", "alt_m = 584.0",
             "[stub]", "position_estimate_s = 1.0", "takeoff_ready_s = 2.0",
             "[daemon]", "auto_takeoff = true", "takeoff_alt_m = 10.0",
             f"state_dir = \"{state}\""]
    for k in range(n):
        e, no = GRID_M * (k % 5), GRID_M * (k // 5)
        lines += ["[[vehicle]]", f"system_id = {k + 1}", f"link = \"udpout:127.0.0.1:{ports[k]}\"",
                  f"start = {{ east_m = {e}, north_m = {no}, up_m = 0.0 }}",
                  f"goal = {{ east_m = {e}, north_m = {no + (LEG_M if flip else 0.0)}, "
                  "up_m = 10.0 }"]
    return "\n".join(lines) + "\n"


def read_proc(pid: int) -> tuple[int, int]:
    """RSS (kB) and open descriptors of a process."""
    rss = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1])
    return rss, len(os.listdir(f"/proc/{pid}/fd"))


STATUS_RE = re.compile(r"ticks (\d+) overruns (\d+) tick_p50_ms ([\d.]+) tick_p99_ms ([\d.]+)")


def run_soak(n: int, seconds: float, out: Path) -> list[Sample]:
    """Fly the soak; return the samples (also written to OUT/soak.json)."""
    out.mkdir(parents=True, exist_ok=True)
    # Absolute: sd_notify ignores a relative NOTIFY_SOCKET, as systemd's does.
    tmp = Path(tempfile.mkdtemp(prefix="soak-", dir=out)).resolve()
    ports = free_udp_ports(n)
    cfg = tmp / "soak.toml"
    flip = True
    cfg.write_text(config(n, ports, flip, tmp / "state"))
    notify_path = tmp / "notify"
    ns = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    ns.bind(str(notify_path))
    ns.setblocking(False)
    stub = start_stub(cfg, tmp / "truth.jsonl", [], n)
    env = dict(os.environ, NOTIFY_SOCKET=str(notify_path), WATCHDOG_USEC="2000000")
    with (tmp / "daemon.log").open("wb") as dlog:
        daemon = subprocess.Popen([sys.executable, "-m", "companion", "run", "--config",
                                   str(cfg)], stderr=dlog, stdout=subprocess.DEVNULL, env=env)
    samples: list[Sample] = []
    status = ""
    legs = timed_out = 0
    arrived_at_swap = 0
    t0 = leg_t0 = time.monotonic()
    # Time-based: the progress counts seconds flown of the soak's total (stderr).
    prog = Progress("soak", round(seconds), "s")
    try:
        while time.monotonic() - t0 < seconds:
            time.sleep(SAMPLE_PERIOD_S)
            while True:
                try:
                    msg = ns.recv(65536).decode()
                except BlockingIOError:
                    break
                for part in msg.split("\n"):
                    if part.startswith("STATUS="):
                        status = part
            if daemon.poll() is not None:
                raise RuntimeError(f"daemon exited: {daemon.returncode}")
            m = STATUS_RE.search(status)
            if m is None and time.monotonic() - t0 > STATUS_TIMEOUT_S:
                raise RuntimeError(f"no STATUS= with tick times from the daemon in "
                                   f"{STATUS_TIMEOUT_S:g} s")
            rss, fds = read_proc(daemon.pid)
            samples.append(Sample(round(time.monotonic() - t0, 1), rss, fds,
                                  float(m.group(3)) if m else 0.0,
                                  float(m.group(4)) if m else 0.0,
                                  int(m.group(1)) if m else 0, int(m.group(2)) if m else 0, legs,
                                  timed_out))
            done = arrivals(tmp / "daemon.log")
            late = time.monotonic() - leg_t0 > LEG_TIMEOUT_S
            if done - arrived_at_swap >= n or late:
                legs += 1
                timed_out += done - arrived_at_swap < n
                arrived_at_swap = done
                leg_t0 = time.monotonic()
                flip = not flip
                cfg.write_text(config(n, ports, flip, tmp / "state"))
                daemon.send_signal(signal.SIGHUP)
            prog.update(min(int(time.monotonic() - t0), prog.total) - prog.done)
        prog.update(prog.total - prog.done)  # the loop ends on time, not on a whole second
        prog.close()
    finally:
        prog.close(ok=False)  # a no-op after the close above; "stopped at" if the soak failed
        stop_processes(daemon, stub)
        ns.close()
    (out / "soak.json").write_text(json.dumps([asdict(s) for s in samples]))
    return samples


def arrivals(log: Path) -> int:
    """'arrived' events in the daemon's log so far."""
    return sum(": arrived" in ln for ln in log.read_text(errors="replace").splitlines())


def plot(samples: list[Sample], png: Path, title: str) -> None:
    """RSS, descriptors and tick percentiles over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [s.t_s / 60.0 for s in samples]
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(t, [s.rss_kb / 1024 for s in samples])
    ax[0].set_ylabel("RSS (MiB)")
    ax[1].plot(t, [s.fds for s in samples])
    ax[1].set_ylabel("open fds")
    ax[2].plot(t, [s.tick_p50_ms for s in samples], label="p50")
    ax[2].plot(t, [s.tick_p99_ms for s in samples], label="p99")
    ax[2].set_ylabel("tick (ms, last 100)")
    ax[2].set_xlabel("minutes")
    ax[2].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=90)


def ticks_from_log(samples: list[Sample], log: Path) -> list[Sample]:
    """Samples with their tick fields taken from the daemon log's status lines instead.

    The daemon logs every STATUS_LOG_EVERY-th STATUS= (every 10 s); each sample gets the
    latest one logged at or before it, timed from the log's first line (the daemon's start).
    """
    import dataclasses
    from datetime import datetime

    stamped: list[tuple[float, re.Match[str]]] = []
    t_first: datetime | None = None
    for ln in log.read_text(errors="replace").splitlines():
        try:
            t = datetime.strptime(ln[:23], "%Y-%m-%d %H:%M:%S,%f")
        except ValueError:
            continue
        t_first = t_first or t
        m = STATUS_RE.search(ln)
        if m:
            stamped.append(((t - t_first).total_seconds(), m))
    out = []
    for x in samples:
        before = [m for t, m in stamped if t <= x.t_s]
        if not before:
            out.append(x)
            continue
        m = before[-1]
        out.append(dataclasses.replace(x, ticks=int(m.group(1)), overruns=int(m.group(2)),
                                       tick_p50_ms=float(m.group(3)),
                                       tick_p99_ms=float(m.group(4))))
    return out


def window_table(samples: list[Sample], window_s: float) -> str:
    """Markdown table: medians of RSS, fds and tick percentiles (max p99) per time window."""
    rows = ["| minutes | RSS median (MiB) | fds median | tick p50 median (ms) | "
            "tick p99 median / max (ms) | legs at end | overruns at end |",
            "|---|---|---|---|---|---|---|"]
    k = 0
    while True:
        part = [x for x in samples if k * window_s <= x.t_s < (k + 1) * window_s]
        if not part:
            break
        rows.append(
            f"| {k * window_s / 60:g}-{(k + 1) * window_s / 60:g} | "
            f"{statistics.median(x.rss_kb for x in part) / 1024:.1f} | "
            f"{statistics.median(x.fds for x in part):g} | "
            f"{statistics.median(x.tick_p50_ms for x in part):.2f} | "
            f"{statistics.median(x.tick_p99_ms for x in part):.1f} / "
            f"{max(x.tick_p99_ms for x in part):.1f} | {part[-1].legs} | {part[-1].overruns} |")
        k += 1
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """Run a soak (or read one back with --from-json), plot it and summarise it."""
    ap = argparse.ArgumentParser(prog="soak", description=__doc__)
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=Path("out/soak"))
    ap.add_argument("--png", type=Path, default=None)
    ap.add_argument("--window-min", type=float, default=5.0, help="summary table window")
    ap.add_argument("--from-json", type=Path, default=None,
                    help="plot and summarise a soak.json written earlier instead of flying")
    ap.add_argument("--ticks-from-log", type=Path, default=None,
                    help="with --from-json: tick times from this daemon.log's status lines")
    a = ap.parse_args(argv)
    if a.from_json:
        s = [Sample(**x) for x in json.loads(a.from_json.read_text())]
        if a.ticks_from_log:
            s = ticks_from_log(s, a.ticks_from_log)
    else:
        s = run_soak(a.vehicles, a.minutes * 60.0, a.out)
    png = a.png or a.out / "soak.png"
    plot(s, png, f"soak: {a.vehicles} stub vehicles, {a.minutes:g} min")
    third = max(1, len(s) // 3)
    for name, part in (("first third", s[:third]), ("last third", s[-third:])):
        rss = sorted(x.rss_kb for x in part)[len(part) // 2]
        fds = sorted(x.fds for x in part)[len(part) // 2]
        p99 = sorted(x.tick_p99_ms for x in part)[len(part) // 2]
        print(f"{name}: RSS median {rss / 1024:.1f} MiB, fds median {fds}, "
              f"tick p99 median {p99:.1f} ms")
    print(f"legs flown: {s[-1].legs if s else 0} ({s[-1].legs_timed_out if s else 0} swapped "
          f"at the {LEG_TIMEOUT_S:g} s timeout); overruns {s[-1].overruns if s else 0}; "
          f"plot {png}")
    print(window_table(s, a.window_min * 60.0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
