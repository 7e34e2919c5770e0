"""Polygons, the fence and the global guide on the whole stack: `sitl-stub` and `companion run`.

Each scenario is flown from the ground (auto take-off) over loopback UDP on free ports; the
stub's truth log is judged with ``compute_report`` knowing the polygons and the fence, and the
stub itself reports any body inside a danger area (it knows them too). The three flights start
together (one thread each), as in test_e2e_figs.py.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from companion.config import load_config
from companion.flightlog import read_flight_log
from companion.scenario import scenario_of
from tests.stack_flight import fly_scenario

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "config" / "scenarios"
NAMES = ("u-pocket.toml", "polygon-block.toml", "fenced-field.toml")


def fly(name: str, tmp: Path) -> tuple[dict[str, Any], str, list[dict[str, Any]]]:
    """Fly config/scenarios/NAME on the stack: the truth report, the stub's log, the flight log."""
    flown = fly_scenario(SCEN / name, tmp)
    return flown.report, flown.stub_log, list(read_flight_log(flown.flight_log))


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
