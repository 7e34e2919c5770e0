"""Polygons, the fence and the global guide on the whole stack: `sitl-stub` and `companion run`.

Each scenario is flown from the ground (auto take-off) over loopback UDP on free ports; the
stub's truth log is judged with ``compute_report`` knowing the polygons and the fence, and the
stub itself reports any body inside a danger area (it knows them too). The three flights start
together (one thread each), as in test_e2e_figs.py.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from companion.config import load_config
from companion.demo import free_udp_ports, stack_config, stop_process, tracks_from_truth
from companion.flightlog import read_flight_log
from companion.report import compute_report
from companion.scenario import scenario_of
from sitl_stub.truth import read_truth_log

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "config" / "scenarios"
BIN = Path(sys.executable).parent
READY_TIMEOUT_S = 15.0
NAMES = ("u-pocket.toml", "polygon-block.toml", "fenced-field.toml")


def fly(name: str, tmp: Path) -> tuple[dict[str, Any], str, list[dict[str, Any]]]:
    """Fly config/scenarios/NAME on the stack: the truth report, the stub's log, the flight log."""
    src = SCEN / name
    cfg = load_config(src)
    run_cfg = tmp / name
    run_cfg.write_text(stack_config(src.read_text(), free_udp_ports(len(cfg.vehicles)),
                                    tmp / "flight.jsonl"))
    truth = tmp / "truth.jsonl"
    stub_log = (tmp / "stub.log").open("wb")
    daemon_log = (tmp / "daemon.log").open("wb")
    procs: list[subprocess.Popen[bytes]] = []
    try:
        stub = subprocess.Popen([str(BIN / "sitl-stub"), "--config", str(run_cfg),
                                 "--truth-log", str(truth)], stderr=stub_log)
        procs.append(stub)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while sum(ln.startswith("vehicle ") for ln in (tmp / "stub.log").read_text().splitlines()) \
                < len(cfg.vehicles):
            assert stub.poll() is None and time.monotonic() < deadline, (tmp / "stub.log").read_text()
            time.sleep(0.1)
        daemon = subprocess.Popen([str(BIN / "companion"), "run", "--config", str(run_cfg)],
                                  stderr=daemon_log)
        procs.append(daemon)
        rc = daemon.wait(cfg.sim.duration_s + 30.0)
        assert rc == 0, (tmp / "daemon.log").read_text()[-3000:]
    finally:
        for p in reversed(procs):
            stop_process(p)
        stub_log.close()
        daemon_log.close()
    sc = scenario_of(cfg)
    rep = compute_report(tracks_from_truth(read_truth_log(truth), sc), cfg.planner, sc.obstacles,
                         shapes=sc.shapes)
    return rep, (tmp / "stub.log").read_text(), list(read_flight_log(tmp / "flight.jsonl"))


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Future[Any]]]:
    """Every flight of this module, started at once."""
    with ThreadPoolExecutor(len(NAMES)) as pool:
        yield {name: pool.submit(fly, name, tmp_path_factory.mktemp(name.split(".")[0]))
               for name in NAMES}


@pytest.mark.parametrize("name", NAMES)
def test_stack_flies_geometry_safely(flights: dict[str, Future[Any]], name: str) -> None:
    rep, stub_log, records = flights[name].result()
    s = rep["system"]
    assert s["all_reached"], rep["vehicles"]
    assert s["danger_entries"] == 0, s
    assert s["min_obstacle_clearance_m"] > 0.0
    assert "danger:" not in stub_log
    meta = records[0]
    cfg = load_config(SCEN / name)
    assert meta["type"] == "meta"
    assert len(meta["polygons"]) == len(scenario_of(cfg).shapes.polygons)
    assert (meta["fence"] is None) == (cfg.geometry.fence is None)
    routes = [r for r in records if r["type"] == "route"]
    assert routes and all(len(r["points"]) >= 2 for r in routes)
