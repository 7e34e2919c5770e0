"""A flight under hostile input: `sitl-stub` and `companion run` through a relay that injects.

Each vehicle's link runs through a UDP relay (one socket per vehicle): the daemon talks to the
relay as if it were the vehicle, the relay forwards both ways and, from that same socket (the
vehicle's own address as the daemon sees it), sends hostile datagrams to the daemon: random
bytes, damaged copies of the vehicle's real datagrams, replays of its real datagrams from
REPLAY_AGE_S and more before, valid frames with impossible values, and now and then a 60 kB
datagram. Seeded; judged on the stub's truth log like the fault matrix (benchmarks.faultrun).

    .venv/bin/python -m benchmarks.hostile [--scenario FILE] [--rate 300] [--seeds 1] [--scale 0.5]

prints, for the clean flight and the hostile one with signing off and on: flight time, the
ratio to the clean one, arrivals, danger entries and the daemon's rejections by reason.
"""

from __future__ import annotations

import argparse
import json
import re
import secrets
import selectors
import socket
import subprocess
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks.faultrun import (
    SCENARIOS,
    Cell,
    Result,
    judge,
    scenario_copy,
    start_daemon,
    start_stub,
)
from companion.demo import free_udp_ports
from tests.harness import stop_processes

REPLAY_AGE_S = 5.0  # replays are of datagrams at least this old
OVERSIZED_BYTES = 60_000
RECORD_CAP = 5000  # real datagrams kept per vehicle for damage and replay
# Share of each kind of hostile datagram (sums to 1).
MIX = {"random": 0.30, "damaged": 0.25, "replayed": 0.25, "impossible": 0.18, "oversized": 0.02}
FLIGHT_TIMEOUT_S = 400.0


@dataclass
class Injected:
    """What the relay sent the daemon besides the real traffic, by kind."""

    sent: Counter[str] = field(default_factory=Counter)


class HostileRelay(threading.Thread):
    """daemon <-> relay <-> stub for each vehicle; hostile datagrams from the relay's sockets."""

    def __init__(self, pairs: list[tuple[int, int]], rate_per_s: float, seed: int) -> None:
        """``pairs``: (stub port, system id) per vehicle; each relay socket takes a free port
        (``ports``), bound here and held, so no other process can take it meanwhile."""
        super().__init__(daemon=True)
        self.rate = rate_per_s
        self.rng = np.random.default_rng(seed)
        self.stop_flag = threading.Event()
        self.injected = Injected()
        self.sel = selectors.DefaultSelector()
        self.socks: list[socket.socket] = []
        self.stub_addr: dict[socket.socket, tuple[str, int]] = {}
        self.sysid: dict[socket.socket, int] = {}
        self.daemon_addr: dict[socket.socket, tuple[str, int]] = {}
        self.recorded: dict[socket.socket, list[tuple[float, bytes]]] = {}
        self.ports: list[int] = []
        for stub_port, sysid in pairs:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            self.ports.append(s.getsockname()[1])
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ)
            self.socks.append(s)
            self.stub_addr[s] = ("127.0.0.1", stub_port)
            self.sysid[s] = sysid
            self.recorded[s] = []
        self.mav = {s: mavlink.MAVLink(None, srcSystem=self.sysid[s], srcComponent=1)
                    for s in self.socks}

    def retarget(self, stub_ports: list[int]) -> None:
        """Forward to these stub ports instead (before ``start``)."""
        for s, port in zip(self.socks, stub_ports, strict=True):
            self.stub_addr[s] = ("127.0.0.1", port)

    def run(self) -> None:
        """Forward until stopped; inject at the set rate, spread over the vehicles."""
        next_t = time.monotonic()
        k = 0
        while not self.stop_flag.is_set():
            for key, _ in self.sel.select(timeout=0.002):
                s = key.fileobj
                assert isinstance(s, socket.socket)
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if addr == self.stub_addr[s]:
                    rec = self.recorded[s]
                    if len(rec) < RECORD_CAP:
                        rec.append((time.monotonic(), data))
                    else:
                        rec[int(self.rng.integers(RECORD_CAP))] = (time.monotonic(), data)
                    if s in self.daemon_addr:
                        s.sendto(data, self.daemon_addr[s])
                else:
                    self.daemon_addr[s] = addr
                    s.sendto(data, self.stub_addr[s])
            now = time.monotonic()
            while self.rate > 0 and now >= next_t:
                s = self.socks[k % len(self.socks)]
                k += 1
                next_t += 1.0 / self.rate
                if s in self.daemon_addr:
                    kind, data = self._hostile(s, now)
                    if data:
                        try:
                            s.sendto(data, self.daemon_addr[s])
                            self.injected.sent[kind] += 1
                        except OSError:
                            self.injected.sent["send_failed"] += 1
        for s in self.socks:
            s.close()

    def _hostile(self, s: socket.socket, now: float) -> tuple[str, bytes]:
        rng = self.rng
        kind = str(rng.choice(list(MIX), p=list(MIX.values())))
        rec = self.recorded[s]
        if kind == "random":
            return kind, rng.bytes(int(rng.integers(1, 300)))
        if kind == "damaged" and rec:
            b = bytearray(rec[int(rng.integers(len(rec)))][1])
            for _ in range(int(rng.integers(1, 4))):
                b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
            return kind, bytes(b)
        if kind == "replayed":
            old = [d for t, d in rec[-2000:] if now - t >= REPLAY_AGE_S]
            if old:
                return kind, old[int(rng.integers(len(old)))]
            return kind, b""
        if kind == "impossible":
            return kind, self._impossible(s)
        if kind == "oversized":
            frames = b"".join(d for _, d in rec[-50:]) or b"\xfd"
            blob = (frames * (OVERSIZED_BYTES // max(1, len(frames)) + 1))[:OVERSIZED_BYTES]
            return kind, blob
        return kind, b""

    def _impossible(self, s: socket.socket) -> bytes:
        """A frame with a valid CRC and values no autopilot sends (out of range, NaN-like)."""
        mav = self.mav[s]
        rng = self.rng
        choice = int(rng.integers(4))
        if choice == 0:  # latitude beyond 90 degrees
            msg = mav.global_position_int_encode(int(rng.integers(2**31)), 950_000_000, 0, 0, 0,
                                                 0, 0, 0, 0)
        elif choice == 1:  # 300 m/s
            msg = mav.global_position_int_encode(int(rng.integers(2**31)), -353632610, 1491652300,
                                                 584000, 0, 30000, 0, 0, 0)
        elif choice == 2:  # altitude 3000 km
            msg = mav.global_position_int_encode(int(rng.integers(2**31)), -353632610, 1491652300,
                                                 2**31 - 1, 2**31 - 1, 0, 0, 0, 0)
        else:  # an ACK for a command never sent, with a result out of the enum
            msg = mav.command_ack_encode(int(rng.integers(65536)), 200, 0, 0, 250, 191)
        data: bytes = msg.pack(mav)
        return data


@dataclass
class Flight:
    """One flight's judged result plus what was injected."""

    label: str
    result: Result
    injected: dict[str, int]


def _with_links(text: str, ports: list[int], key_file: Path | None) -> str:
    """``text`` with the k-th vehicle's link on ``ports[k]`` (and signing keys if given)."""
    it = iter(ports)

    def link(m: re.Match[str]) -> str:
        line = f'link = "udpout:127.0.0.1:{next(it)}"'
        if key_file is not None:
            line += f'\nsigning_key_file = "{key_file}"\nsigning_required = true'
        return line

    return re.sub(r'^link = "udpout:127\.0\.0\.1:\d+"$', link, text, flags=re.M)


def fly(src: Path, out_dir: Path, *, rate_per_s: float, signing: bool, seed: int = 1,
        scale: float = 1.0, timeout_s: float = FLIGHT_TIMEOUT_S) -> Flight:
    """Fly ``src`` through the relay at ``rate_per_s`` hostile datagrams/s (0: clean)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cell = Cell("hostile" if rate_per_s else "clean")
    base = scenario_copy(src, out_dir, cell, scale=scale).read_text()
    n = base.count("[[vehicle]]")
    sysids = [int(x) for x in re.findall(r"^system_id = (\d+)$", base, flags=re.M)]
    stub_ports = free_udp_ports(n)
    # The relay's sockets are bound (to free ports) and held from here; none may be a stub's.
    relay = HostileRelay(list(zip(stub_ports, sysids, strict=True)), rate_per_s, seed)
    while set(relay.ports) & set(stub_ports):
        stub_ports = [p for p in free_udp_ports(2 * n) if p not in relay.ports][:n]
        relay.retarget(stub_ports)
    relay_ports = relay.ports
    key = None
    if signing:
        key = out_dir / "signing.key"
        key.write_bytes(secrets.token_bytes(32))
        key.chmod(0o600)
    stub_cfg = out_dir / "stub.toml"
    daemon_cfg = out_dir / "daemon.toml"
    stub_cfg.write_text(_with_links(base, stub_ports, key))
    daemon_cfg.write_text(_with_links(base, relay_ports, key))
    relay.start()
    truth = out_dir / "truth.jsonl"
    dlog = out_dir / "daemon.log"
    extra = ["--seed", str(seed)] + (["--signing-key-file", str(key)] if key else [])
    stub = start_stub(stub_cfg, truth, extra, n)
    t0 = time.monotonic()
    daemon: subprocess.Popen[bytes] = start_daemon(daemon_cfg, dlog)
    notes: list[str] = []
    try:
        while daemon.poll() is None and time.monotonic() - t0 < timeout_s:
            time.sleep(0.2)
        if daemon.poll() is None:
            notes.append(f"timeout after {timeout_s:g} s")
        duration = round(time.monotonic() - t0, 1)
    finally:
        stop_processes(daemon, stub)
        relay.stop_flag.set()
        relay.join(5.0)
    res = judge(src.stem, cell, out_dir, stub_cfg, duration, [daemon.returncode], notes)
    label = "clean" if not rate_per_s else f"hostile, signing {'on' if signing else 'off'}"
    return Flight(label, res, dict(relay.injected.sent))


def rejections(dlog: Path) -> dict[str, int]:
    """Counts by reason from the daemon's last STATUS line (``stopped:``)."""
    text = dlog.read_text(errors="replace")
    last = [ln for ln in text.splitlines() if "stopped:" in ln]
    if not last:
        return {}
    out: dict[str, int] = {}
    for name in ("bad_crc", "bad_sig", "unknown_id", "ingress_dropped"):
        m = re.search(rf"{name} (\d+)", last[-1])
        if m:
            out[name] = int(m.group(1))
    m = re.search(r"\[([^\]]*)\]", last[-1])
    if m:
        for kv in m.group(1).split(","):
            k, _, v = kv.partition("=")
            out[k] = int(v)
    return out


def main() -> None:
    """Clean, hostile unsigned and hostile signed flights of one scenario; print the table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=Path, default=SCENARIOS / "fig6-multi-obstacle.toml")
    ap.add_argument("--rate", type=float, default=300.0, help="hostile datagrams/s, all vehicles")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=Path("bench-out/hostile"))
    a = ap.parse_args()
    for seed in range(1, a.seeds + 1):
        flights = [(fly(a.scenario, a.out / f"s{seed}-{name}", rate_per_s=rate, signing=signing,
                        seed=seed, scale=a.scale), a.out / f"s{seed}-{name}")
                   for name, rate, signing in (("clean", 0.0, False),
                                               ("hostile-unsigned", a.rate, False),
                                               ("hostile-signed", a.rate, True))]
        clean_s = flights[0][0].result.duration_s
        for f, d in flights:
            r = f.result
            print(json.dumps({"seed": seed, "flight": f.label, "time_s": r.duration_s,
                              "ratio": round(r.duration_s / clean_s, 2),
                              "arrived": f"{r.arrived}/{r.vehicles}",
                              "danger_entries": r.danger_entries,
                              "min_separation_m": r.min_separation_m,
                              "min_clearance_m": r.min_clearance_m,
                              "injected": f.injected, "rejected": rejections(d / "daemon.log")}))

if __name__ == "__main__":
    main()

