"""The paper's figures on the whole stack in real time: `sitl-stub` and `companion run` processes.

Each test flies a full scenario file from the ground (auto take-off) over loopback UDP on
free ports and judges the stub's truth log with ``compute_report``. Fig. 6 is flown by the
demo (`python -m companion.demo --json`), whose default scenario it is.

The three flights start together (a module fixture, one thread each) and each test waits
for its own: xdist's load scheduler hands consecutive tests of a file to one worker, where
they would otherwise fly one after the other (measured: 380 s instead of ~130 s).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from companion.config import load_config
from companion.demo import (
    decisions_from_flight_log,
    embedded_scenario,
    tracks_from_truth,
)
from companion.report import compute_report
from companion.scenario import scenario_of
from sitl_stub.truth import read_truth_log
from tests.stack_flight import fly_scenario

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "config" / "scenarios"


def fly(name: str, tmp: Path) -> dict[str, Any]:
    """Fly config/scenarios/NAME on sitl-stub + companion run; the report on the truth log."""
    flown = fly_scenario(SCEN / name, tmp)
    rep = flown.report
    rep["yielded"], rep["escaped"] = decisions_from_flight_log(flown.flight_log)
    return rep


def by_id(rep: dict[str, Any]) -> dict[int, dict[str, Any]]:
    return {int(v["id"]): v for v in rep["vehicles"]}


def assert_safe(rep: dict[str, Any]) -> None:
    s = rep["system"]
    assert s["all_reached"], rep["vehicles"]
    assert s["danger_entries"] == 0, s


def fly_demo(tmp: Path) -> tuple[subprocess.CompletedProcess[str], Path]:
    """`python -m companion.demo --json --out TMP/out`, run in TMP."""
    out = tmp / "out"
    p = subprocess.run([sys.executable, "-m", "companion.demo", "--json", "--out", str(out)],
                       capture_output=True, text=True, timeout=300, check=False, cwd=tmp)
    return p, out


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Future[Any]]]:
    """Every flight of this module, started at once; each cleans up its own processes."""
    with ThreadPoolExecutor(3) as pool:
        yield {
            name: pool.submit(fly, name, tmp_path_factory.mktemp(name.split("-")[0]))
            for name in ("fig4-local-minimum.toml", "fig5-two-uav.toml")
        } | {"demo": pool.submit(fly_demo, tmp_path_factory.mktemp("demo"))}


def test_fig4_local_minimum_escaped(flights: dict[str, Future[Any]]) -> None:
    rep = flights["fig4-local-minimum.toml"].result()
    assert_safe(rep)
    assert rep["escaped"] == [1]
    assert by_id(rep)[1]["min_obstacle_clearance_m"] > 0.0


def test_fig5_single_yield(flights: dict[str, Future[Any]]) -> None:
    rep = flights["fig5-two-uav.toml"].result()
    assert_safe(rep)
    v = by_id(rep)
    assert rep["yielded"] == [3]
    assert v[2]["max_cross_track_m"] < 1.0
    assert v[3]["max_cross_track_m"] > 3.0  # it changed course (it passes behind UAV 2)
    assert rep["system"]["min_separation_m"] > 15.0


def test_fig6_demo_json_full_stack(flights: dict[str, Future[Any]]) -> None:
    p, out = flights["demo"].result()
    assert p.returncode == 0, p.stderr[-3000:]
    rep = json.loads(p.stdout)  # stdout is the JSON report and nothing else
    assert_safe(rep)
    assert rep["daemon_exit"] == 0
    assert [v["id"] for v in rep["vehicles"]] == [1, 2, 3]
    for key in ("min_separation_m", "min_obstacle_clearance_m", "energy", "duration_s"):
        assert key in rep["system"]
    assert {"yielded", "escaped"} <= rep.keys()
    for f in ("demo.png", "truth.jsonl", "flight.jsonl", "stub.log", "daemon.log"):
        assert (out / f).stat().st_size > 0, f
    # The report is what the truth says: judge the kept truth log independently.
    cfg = load_config(embedded_scenario())
    sc = scenario_of(cfg)
    truth = read_truth_log(out / "truth.jsonl")
    again = compute_report(tracks_from_truth(truth, sc), cfg.planner, sc.obstacles)
    assert again["system"]["danger_entries"] == 0
    for v, goal in zip(again["vehicles"], sc.goals, strict=True):
        end = truth[v["id"]].enu[-1]
        assert math.dist(end[:2], goal[:2]) < 2 * cfg.planner.arrival_tolerance_m
    assert again["system"]["min_separation_m"] == rep["system"]["min_separation_m"]
