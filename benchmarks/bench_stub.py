"""Benchmark: one sitl-stub process serving N vehicles at the personality's default stream load.

For each N (default 1, 10, 100) it starts ``sitl-stub --vehicles N --base-port P
--autopilot px4`` (PX4's onboard link: ~400 msg/s, ~24 kB/s per vehicle), talks to every
vehicle from its own UDP socket (a heartbeat a second, as a ground station would; with
``--autopilot ardupilot`` it also asks for GLOBAL_POSITION_INT at 10 Hz, as the daemon does),
counts every frame, its bytes and GLOBAL_POSITION_INT per vehicle from the frame headers for
``--seconds``, and reads the stub's CPU time from /proc.

    .venv/bin/python benchmarks/bench_stub.py --vehicles 1,10,100 --seconds 10
"""

from __future__ import annotations

import argparse
import os
import selectors
import socket
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.stub_process import free_consecutive_udp_ports

GPI = 33
READY_TIMEOUT_S = 30.0
HEARTBEAT_PERIOD_S = 1.0
ARDUPILOT_GPI_INTERVAL_US = 100_000  # what the daemon asks for: 10 Hz
PASS_FRACTION = 0.95  # sustained: at least this share of the personality's default rate
PX4_GPI_HZ = 50.0  # PX4 onboard link GLOBAL_POSITION_INT (facts file, "Stream load")
ARDUPILOT_GPI_HZ = 1e6 / ARDUPILOT_GPI_INTERVAL_US


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, from /proc (Linux)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


def count_frames(data: bytes) -> tuple[int, int]:
    """(frames, GLOBAL_POSITION_INT frames) in one datagram: a MAVLink 2 header walk."""
    n, gpi, pos, end = 0, 0, 0, len(data)
    while pos + 10 <= end and data[pos] == 0xFD:
        msgid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
        gpi += msgid == GPI
        n += 1
        pos += 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
    return n, gpi


@dataclass
class Result:
    """What one run measured."""

    command: str
    vehicles: int
    ready: int
    span_s: float
    frames: list[int]
    gpi: list[int]
    nbytes: int
    cpu_pct: float

    def line(self) -> str:
        """One summary line."""
        s = self.span_s
        rates = [g / s for g in self.gpi]
        return (f"{self.vehicles:4d} vehicles: {sum(self.frames) / s:8.0f} msg/s "
                f"({sum(self.frames) / s / self.vehicles:5.0f} per vehicle), "
                f"{self.nbytes / s / self.vehicles / 1000:5.1f} kB/s per vehicle, "
                f"GLOBAL_POSITION_INT per vehicle min {min(rates):5.1f} / median "
                f"{statistics.median(rates):5.1f} Hz, stub CPU {self.cpu_pct:5.1f} % of one core")


def run(n: int, autopilot: str, seconds: float, warmup: float) -> Result:
    """Start a stub with ``n`` vehicles, measure for ``seconds`` after ``warmup``."""
    base = free_consecutive_udp_ports(n)
    cmd = [sys.executable, "-m", "sitl_stub", "--vehicles", str(n), "--base-port", str(base),
           "--autopilot", autopilot]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    ready = 0
    t0 = time.monotonic()
    while ready < n and time.monotonic() - t0 < READY_TIMEOUT_S:
        if proc.stderr.readline().startswith("vehicle "):
            ready += 1
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    hb_bytes = hb.pack(gcs)
    sel = selectors.DefaultSelector()
    socks = []
    for k in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        s.bind(("127.0.0.1", 0))
        s.connect(("127.0.0.1", base + k))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, k)
        socks.append(s)
        if autopilot == "ardupilot":
            s.send(gcs.command_long_encode(k + 1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                           GPI, ARDUPILOT_GPI_INTERVAL_US, 0, 0, 0, 0, 0)
                   .pack(gcs))
    frames, gpi = [0] * n, [0] * n
    nbytes = 0
    next_hb = 0.0
    measure_from = time.monotonic() + warmup
    end = measure_from + seconds
    cpu0, wall0 = None, 0.0
    while (now := time.monotonic()) < end:
        if now >= next_hb:
            for s in socks:
                s.send(hb_bytes)
            next_hb = now + HEARTBEAT_PERIOD_S
        if cpu0 is None and now >= measure_from:
            cpu0, wall0 = cpu_seconds(proc.pid), now
            frames, gpi, nbytes = [0] * n, [0] * n, 0
        for key, _ in sel.select(timeout=0.05):
            k = key.data
            sock = socks[k]
            while True:
                try:
                    data = sock.recv(65536)
                except BlockingIOError:
                    break
                f, g = count_frames(data)
                frames[k] += f
                gpi[k] += g
                nbytes += len(data)
    assert cpu0 is not None
    cpu1, wall1 = cpu_seconds(proc.pid), time.monotonic()
    proc.terminate()
    proc.wait(timeout=10)
    for s in socks:
        s.close()
    span = wall1 - wall0
    return Result(" ".join(cmd[2:]), n, ready, span, frames, gpi, nbytes,
                  100.0 * (cpu1 - cpu0) / span)


def main() -> int:
    """Run the benchmark; print the figures; 0 if every vehicle kept its position rate."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default="1,10,100", help="comma-separated fleet sizes")
    ap.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--warmup", type=float, default=4.0)
    args = ap.parse_args()
    want = PX4_GPI_HZ if args.autopilot == "px4" else ARDUPILOT_GPI_HZ
    ok = True
    for n in (int(x) for x in args.vehicles.split(",")):
        r = run(n, args.autopilot, args.seconds, args.warmup)
        print(f"command: {r.command}  (measured {r.span_s:.1f} s after {args.warmup:g} s "
              f"warm-up; ready {r.ready}/{n})")
        print(r.line(), flush=True)
        ok = ok and min(r.gpi) / r.span_s >= PASS_FRACTION * want
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
