"""`companion status` and /metrics against the daemon flying the stub (real processes, loopback)."""

from __future__ import annotations

import json
import math
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from companion.demo import free_udp_ports
from tests.status_flight import OBSTACLE, SPACING_M, companion, flying, free_tcp_port, http_get, status

pytestmark = pytest.mark.integration

SAMPLE_GAP_S = 2.0  # between two reads of a flight
MAX_SPEED_MPS = 10.0  # the planner's default v_max
WATCH_STOP_S = 30.0  # Ctrl-C to exit: a loaded two-core CI machine took over 10 s


def metric(text: str, name: str, labels: str = "") -> float:
    """The value of one sample in Prometheus text format (AssertionError if absent)."""
    m = re.search(rf"^{re.escape(name + labels)} (\S+)$", text, re.M)
    assert m, f"{name}{labels} not in\n{text}"
    return float(m.group(1))


# `python -m companion ARGS` as from a terminal: Ctrl-C raises KeyboardInterrupt and is not
# blocked, whatever the test worker's signal state (an ignored or blocked SIGINT is inherited
# across exec, and Python keeps an ignored one).
AS_FROM_A_TERMINAL = (
    "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); "
    "sys.argv = ['companion', *sys.argv[1:]]; runpy.run_module('companion', run_name='__main__')"
)


def watch_twice(config: Path, err: Path) -> list[dict[str, Any]]:
    """Two answers of `companion status --watch --json`, then Ctrl-C (which must exit 0)."""
    # -X faulthandler: should Ctrl-C not end it, SIGABRT makes it print where it is.
    with err.open("w") as stderr:
        proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-c", AS_FROM_A_TERMINAL,
                                 "status", "--watch", "--json", "--config", str(config)],
                                stdout=subprocess.PIPE, stderr=stderr, text=True)
    assert proc.stdout is not None
    try:
        lines = [proc.stdout.readline() for _ in range(2)]
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(WATCH_STOP_S)
        except subprocess.TimeoutExpired:
            sig = [line for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines()
                   if line.startswith(("SigBlk", "SigIgn", "SigCgt", "State"))]
            proc.send_signal(signal.SIGABRT)
            proc.wait(WATCH_STOP_S)
            raise AssertionError(f"Ctrl-C did not end it within {WATCH_STOP_S:g} s ({sig}); where "
                                 "it was:\n" + err.read_text()) from None
    assert rc == 0, err.read_text()
    return [json.loads(line) for line in lines]


def test_status_and_metrics_during_a_flight(tmp_path: Path) -> None:
    with flying(tmp_path, n=2, status_keys={"metrics": True}) as f:
        first = status(f.config)
        code, m1 = http_get(f.url + "/metrics")
        t1 = time.monotonic()
        assert code == 200
        time.sleep(SAMPLE_GAP_S)
        second = status(f.config)
        code, m2 = http_get(f.url + "/metrics")
        elapsed = time.monotonic() - t1
        assert code == 200
        table = companion("status", "--config", str(f.config))
        code, snap_text = http_get(f.url + "/snapshot.json")
        assert code == 200
        watched = watch_twice(f.config, tmp_path / "watch.err")
    # --watch --json: one compact JSON answer per line, each newer than the one before.
    assert len(watched) == 2 and watched[1]["t_s"] > watched[0]["t_s"]
    assert [v["sysid"] for v in watched[1]["vehicles"]] == [1, 2]
    # The live map's frame: integer columns with units in the keys, geometry as lists.
    snap = json.loads(snap_text)
    sv = snap["vehicles"]
    assert sv["id"] == [1, 2] and sv["has_pos"] == [True, True]
    assert sv["state"] == ["healthy"] * 2 and sv["mode"] == ["GUIDED"] * 2
    dt = abs(snap["t_s"] - second["t_s"])  # read later: at most this many seconds of flight apart
    for k, rec in enumerate(second["vehicles"]):
        assert abs(sv["north_cm"][k] / 100 - rec["north_m"]) <= MAX_SPEED_MPS * dt + 1.0
        assert abs(sv["east_cm"][k] / 100 - rec["east_m"]) <= MAX_SPEED_MPS * dt + 1.0
        assert abs(sv["lat_e7"][k] / 1e7 - rec["lat_deg"]) <= (MAX_SPEED_MPS * dt + 1.0) / 1.1e5
        assert (sv["goal_east_cm"][k], sv["goal_north_cm"][k]) == (round(SPACING_M * k * 100), 40000)
        assert snap["links"][sv["link"][k]] == rec["link"]
    assert snap["obstacles"] == [{"name": "", "center": list(OBSTACLE[0]), "danger_radius_m": OBSTACLE[1]}]
    assert snap["radii"] == {"danger_m": 15.0, "warning_m": 115.0, "obstacle_warning_band_m": 50.0}
    assert all(snap[k] == [] for k in ("polygons", "fence", "routes", "traffic"))
    assert snap["origin"]["lat_deg"] == pytest.approx(-35.363261)
    # `companion status --json`: every vehicle, flying to its goal under our setpoints.
    v1, v2 = first["vehicles"], second["vehicles"]
    assert [v["sysid"] for v in v2] == [1, 2]
    for a, b in zip(v1, v2, strict=True):
        assert (b["state"], b["mode"], b["armed"], b["leg"]) == ("healthy", "GUIDED", True, "1/1")
        assert b["data_age_s"] < 1.0
        assert 5.0 <= b["setpoint_hz"] <= 11.0  # 10 Hz tick
        assert b["north_m"] > a["north_m"] + 5.0  # flew north between the reads
        assert b["goal_distance_m"] < a["goal_distance_m"] - 5.0
        assert math.isclose(b["goal_distance_m"], math.dist(
            (b["east_m"], b["north_m"], b["up_m"]), (b["east_m"], 400.0, 10.0)), abs_tol=0.5)
        assert isinstance(b["yielding"], bool) and isinstance(b["escaping"], bool)
    assert second["fleet"]["ticks"] > first["fleet"]["ticks"]
    # The table: a header, one line per vehicle, the counters.
    assert table.returncode == 0, table.stderr
    lines = table.stdout.splitlines()
    assert lines[0].split() == ["ID", "SYSID", "NAME", "LINK", "MODE", "ARMED", "LEG", "GOAL_M",
                                "AVOID", "AGE_S", "SP_HZ"]
    assert [ln.split()[1:7:5] for ln in lines[1:3]] == [["1", "1/1"], ["2", "1/1"]]
    assert lines[3].startswith("ticks ")
    # /metrics: counters move, states and safety figures match the flight.
    for name in ("companion_ticks_total", "companion_setpoints_sent_total", "companion_tick_seconds_count"):
        assert metric(m2, name) > metric(m1, name) > 0, name
    ticks = metric(m2, "companion_ticks_total") - metric(m1, "companion_ticks_total")
    assert 5.0 * elapsed <= ticks <= 10.0 * elapsed + 3  # the 10 Hz tick between the scrapes
    sent = metric(m2, "companion_setpoints_sent_total") - metric(m1, "companion_setpoints_sent_total")
    assert sent >= 2 * 0.5 * ticks  # both vehicles get one per tick (some ticks may drop one)
    assert metric(m2, "companion_tick_seconds_bucket", '{le="+Inf"}') == metric(
        m2, "companion_tick_seconds_count")
    assert metric(m2, "companion_tick_seconds_bucket", '{le="0.1"}') >= 0.9 * metric(
        m2, "companion_tick_seconds_count")
    assert metric(m2, "companion_vehicles", '{state="healthy"}') == 2
    assert metric(m2, "companion_vehicles", '{state="lost"}') == 0
    assert metric(m2, "companion_vehicles_commanded") == 2
    assert metric(m2, "companion_tick_overruns_total") >= 0
    # Side by side SPACING_M apart: the closest pair is that far apart (GPS noise is off).
    assert SPACING_M - 2.0 < metric(m2, "companion_min_separation_meters") < SPACING_M + 2.0
    # Clearance: at most what it is now (the window includes now), at least the best possible.
    (ce, cn), r = OBSTACLE
    now = min(math.hypot(v["east_m"] - ce, v["north_m"] - cn) - r for v in v2)
    clearance = metric(m2, "companion_min_obstacle_clearance_meters")
    assert ce - r - 1.0 <= clearance <= now + 6.0  # 0.5 s samples at up to 10 m/s
    assert clearance <= metric(m1, "companion_min_obstacle_clearance_meters")
    assert re.search(r'^companion_rejected_messages_total\{reason="bad_crc"\} 0\.0$', m2, re.M)
    # Units in the names, counters end in _total (Prometheus conventions).
    for line in m2.splitlines():
        if line.startswith("# TYPE"):
            _, _, name, kind = line.split()
            assert name.startswith("companion_")
            assert kind != "counter" or name.endswith("_total"), name


def test_status_without_a_daemon_is_one_line(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[daemon]\ncontrol_socket = "{tmp_path}/none.sock"\n'
                   '[[vehicle]]\nsystem_id = 1\ngoal = { east_m = 0.0, north_m = 0.0 }\n')
    r = companion("status", "--config", str(cfg))
    assert r.returncode == 1
    assert r.stderr == f"companion: no companion daemon is running ({tmp_path}/none.sock: no such socket)\n"
    assert r.stdout == ""
    bad = tmp_path / "bad.toml"
    bad.write_text('[status]\nhttp_listen = "0.0.0.0:8080"\n')
    r = companion("status", "--config", str(bad))
    assert r.returncode == 78 and "Traceback" not in r.stderr
    assert f"{bad}:1: status.token_file: is required when http_listen is not on loopback" in r.stderr


def run_config(tmp: Path, status_table: str) -> Path:
    """A one-vehicle config whose link opens without a vehicle, with ``status_table`` keys."""
    port = free_udp_ports(1)[0]
    cfg = tmp / "c.toml"
    cfg.write_text(f'[daemon]\ncontrol_socket = "{tmp}/run/control.sock"\n[status]\n{status_table}\n'
                   f'[[vehicle]]\nsystem_id = 1\nlink = "udpout:127.0.0.1:{port}"\n'
                   "goal = { east_m = 0.0, north_m = 0.0 }\n")
    return cfg


def test_http_port_in_use_is_one_line_exit_1(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        cfg = run_config(tmp_path, f'http_listen = "127.0.0.1:{port}"')
        r = companion("run", "--config", str(cfg), timeout=30.0)
    assert r.returncode == 1
    in_use = f"companion: status http_listen 127.0.0.1:{port}: Address already in use"
    assert r.stderr.splitlines()[-1] == in_use
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "run" / "control.sock").exists()


def test_token_file_readable_by_others_is_a_config_error(tmp_path: Path) -> None:
    token = tmp_path / "token"
    token.write_text("secret\n")
    token.chmod(0o644)
    cfg = run_config(tmp_path, f'http_listen = "127.0.0.1:{free_tcp_port()}"\ntoken_file = "{token}"')
    r = companion("run", "--config", str(cfg), timeout=30.0)
    assert r.returncode == 78 and "Traceback" not in r.stderr
    assert r.stderr.splitlines()[-1] == (f"{cfg}: status.token_file: token file {token} is readable by "
                                         "others (mode 0644); chmod 0600")
