"""Benchmark: one sitl-stub process serving N vehicles (default 200) at 10 Hz telemetry.

Starts ``sitl-stub --vehicles N --base-port P``, talks to every vehicle from its own UDP
socket (a heartbeat a second, as a ground station would), counts GLOBAL_POSITION_INT per
vehicle from the frame headers for ``--seconds``, and reads the stub's CPU time from /proc.
Prints the achieved rate per vehicle and the stub's CPU %.

    .venv/bin/python benchmarks/bench_stub.py --vehicles 200 --seconds 20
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

from pymavlink.dialects.v20 import ardupilotmega as mavlink

GPI = 33
READY_TIMEOUT_S = 30.0


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, from /proc (Linux)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


def free_run(n: int) -> int:
    """A base port with n consecutive free UDP ports."""
    for base in range(20000, 60000 - n, n + 7):
        socks: list[socket.socket] = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port run")


def count_gpi(data: bytes) -> int:
    """GLOBAL_POSITION_INT frames in one datagram (MAVLink 2 header walk, no decoding)."""
    n, pos, end = 0, 0, len(data)
    while pos + 10 <= end and data[pos] == 0xFD:
        msgid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
        n += msgid == GPI
        pos += 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
    return n


def main() -> int:
    """Run the benchmark; print the figures; 0 if every vehicle kept >= 9.5 Hz."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--warmup", type=float, default=3.0)
    args = ap.parse_args()
    n = args.vehicles
    base = free_run(n)
    cmd = [sys.executable, "-m", "sitl_stub", "--vehicles", str(n), "--base-port", str(base)]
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
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", 0))
        s.connect(("127.0.0.1", base + k))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, k)
        socks.append(s)
    counts = [0] * n
    next_hb = 0.0
    start = time.monotonic()
    measure_from = start + args.warmup
    end = measure_from + args.seconds
    cpu0 = None
    while (now := time.monotonic()) < end:
        if now >= next_hb:
            for s in socks:
                s.send(hb_bytes)
            next_hb = now + 1.0
        if cpu0 is None and now >= measure_from:
            cpu0, wall0 = cpu_seconds(proc.pid), now
            counts = [0] * n
        for key, _ in sel.select(timeout=0.05):
            sock = socks[key.data]
            while True:
                try:
                    data = sock.recv(65536)
                except BlockingIOError:
                    break
                counts[key.data] += count_gpi(data)
    assert cpu0 is not None
    cpu1, wall1 = cpu_seconds(proc.pid), time.monotonic()
    proc.terminate()
    proc.wait(timeout=10)
    span = wall1 - wall0
    rates = [c / span for c in counts]
    cpu_pct = 100.0 * (cpu1 - cpu0) / span
    print(f"command: {' '.join(cmd[2:])}  (measured {span:.1f} s after {args.warmup:g} s warm-up)")
    print(f"vehicles: {n}  ready: {ready}")
    print(
        "GLOBAL_POSITION_INT per vehicle [Hz]: "
        f"min {min(rates):.2f}  median {statistics.median(rates):.2f}  max {max(rates):.2f}"
    )
    print(f"total telemetry: {sum(counts) / span:.0f} GLOBAL_POSITION_INT/s")
    print(f"stub CPU: {cpu_pct:.1f} % of one core")
    return 0 if min(rates) >= 9.5 else 1


if __name__ == "__main__":
    sys.exit(main())
